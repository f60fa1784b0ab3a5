"""The live bench: nodes (simulator, demodulator, logger) driven by ``update(now_ns, frames)``,
the loop that runs a node on a bus, and the bench that runs them together."""
