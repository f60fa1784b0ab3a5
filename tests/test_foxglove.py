from hil.protocol import wire
from hil.recording import foxglove


def test_checked_in_layout_is_current():
    # regenerate with: .venv/bin/python -c "from hil.recording import foxglove; foxglove.write()"
    assert foxglove.LAYOUT_PATH.read_text() == foxglove.text()


def test_every_plotted_path_is_a_dbc_signal():
    paths = foxglove.signal_paths(foxglove.build())
    assert len(paths) >= 10
    for p in paths:
        topic, sig = p.rsplit(".", 1)
        msg = wire.message(topic.removeprefix("/can/"))
        assert sig in [s.name for s in msg.signals], p


def test_layout_tree_names_only_defined_panels():
    layout = foxglove.build()

    def leaves(node):
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])
