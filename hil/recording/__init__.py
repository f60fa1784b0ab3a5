"""Recordings: MCAP files (writing, reading, frame batches), decoding them into a
:class:`~hil.recording.model.Run`, and the Foxglove layout that opens them."""
