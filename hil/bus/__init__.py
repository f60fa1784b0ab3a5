"""The bus: python-can behind one small interface, its configuration, reconnection, socket
counters, python-can's log files, and the vcan and network-namespace set-up."""
