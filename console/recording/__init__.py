"""Recording and what is done with a recording: the MCAP writer and reader, the store of a
console's recordings, replay and re-simulation, and the run report.

* :mod:`.writer` — :class:`~console.recording.writer.Recorder` (never blocks the loop)
* :mod:`.scene` — the ``/scene`` channel (``foxglove.SceneUpdate``: DW fan, obstacles,
  tracks, hull, zones); ``foxglove_schemas/`` Foxglove's published JSON Schemas
* :mod:`.layout` — the Foxglove layout of docs/foxglove-layout.json
* :mod:`.reader` — :class:`~console.recording.reader.McapLog`
* :mod:`.store` — the console's recordings directory
* :mod:`.replay` — replay streams, the log backend, re-simulation
* :mod:`.report` — ``usv-console report``: figures and tables of a run
"""
