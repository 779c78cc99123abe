"""The run-time layer: the loop, the safety layer and watchdog, the operator's typed commands,
the session assembly, and the live console runtime behind the API (the clocks it runs on are
the leaf :mod:`console.clocks`).

* :mod:`.loop` — :class:`~console.runtime.loop.GNCLoop`: read → estimate → guidance → control
* :mod:`.safety` — the thrust filter and the loop watchdog
* :mod:`.commands` — typed operator commands: one ``validate``, one ``apply``
* :mod:`.session` — :class:`~console.runtime.session.Session`: the one place a run is built
* :mod:`.live` — :class:`~console.live.runtime.ConsoleRuntime`: the loop in a worker thread
"""
