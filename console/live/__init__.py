"""The live console: :class:`~console.live.runtime.ConsoleRuntime` runs the loop of
:mod:`console.runtime` in a worker thread on the simulator, the devices or a recording
(:mod:`.replay`), takes the operator's typed commands, records, and publishes the snapshots
the API and the view read. It sits above the run-time layer and the recordings, below the
API, the view and the applications.
"""
