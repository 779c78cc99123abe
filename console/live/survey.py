"""The survey as a console mode (issue 20 item 3): the map-generation phase of thesis App. C
on the running console, the vessel exploring by itself (frontiers, as ``usv-console
survey``) or driven by the operator (``/teleop``), and the products saved on request.

``POST /api/survey {"action": "start", "drive": "explore" | "teleop"}`` restarts the run on
the console's scenario as a survey (every cell unknown, the in-loop SLAM on, unknown cells
not water for the planner: ``console.missions.survey.survey_config``); ``stop`` ends the
exploring (the vessel holds; what was gathered stays); ``save`` with a ``name`` writes
``NAME.yaml/.pgm`` (the SLAM map), ``NAME.mocap.toml`` (thesis 5.1.3), ``NAME.png`` and
``NAME.json`` into ``<recordings folder>/surveys/``. ``GET /api/survey`` says how far it is.

The survey lives in the loop thread (:meth:`ConsoleSurvey.tick` after every control tick,
cheap between its checks 2 s apart); readers get :attr:`ConsoleSurvey.status`, a new dict
on every change (a snapshot, never a lock the loop waits on). Saving takes the maps on the
loop thread (copies) and writes the files on the caller's thread.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Callable

import numpy as np

from console.missions.survey import SurveyResult, Surveyor, write_products

NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
DRIVES = ("explore", "teleop")


class ConsoleSurvey:
    """One survey on the console: the :class:`~console.missions.survey.Surveyor` and its state."""

    def __init__(self, stack: Any, scenario: Any, drive: str, t0: float,
                 on_goal: Callable[[np.ndarray, float], None],
                 event: Callable[[str], None]) -> None:
        if drive not in DRIVES:
            raise ValueError(f"drive must be one of {', '.join(DRIVES)}, got {drive!r}")
        self.drive = drive
        self.t0 = float(t0)
        self.event = event
        self.exploring = drive == "explore"
        self.stopped = False
        self.surveyor = Surveyor(stack, scenario, explore=self.exploring, on_goal=on_goal)
        self.saved: list[str] = []
        self._n = (-1, -1, False)
        self.status: dict[str, Any] = {}
        self._publish(t0)

    def stop(self, t: float) -> None:
        """End the exploring (the data stays for saving); the caller stops the vessel."""
        self.exploring = False
        self.stopped = True
        self.surveyor.explore = False
        self.event(f"survey stopped by the operator at {t - self.t0:.0f} s")
        self._publish(t, force=True)

    def tick(self, t: float, guidance: bool, frame: Any, snap: Any, eta: Any) -> None:
        sv = self.surveyor
        was_done = sv.done
        sv.tick(t)
        if guidance:
            sv.observe(frame, snap, eta)
        if sv.done and not was_done:
            self.exploring = False
            cov = sv.coverage[-1][1] if sv.coverage else None
            self.event(f"survey complete: {sv.st['why']}" + (
                f"; coverage {100 * cov:.1f} %" if cov is not None else "")
                + "; save it with POST /api/survey {\"action\": \"save\", \"name\": ...}")
        self._publish(t)

    def _publish(self, t: float, force: bool = False) -> None:
        sv = self.surveyor
        key = (len(sv.coverage), sv.st["targets"], sv.done)
        if key == self._n and not force:
            return
        self._n = key
        self.status = {
            "active": not self.stopped and (self.exploring or self.drive == "teleop"
                                            and not sv.done),
            "drive": self.drive, "exploring": self.exploring,
            "elapsed_s": round(t - self.t0, 1),
            "coverage": sv.coverage[-1][1] if sv.coverage else None,
            "time_to_95_s": None if sv.t95 is None else round(sv.t95 - self.t0, 1),
            "targets": sv.st["targets"], "given_up": sv.st["given_up"],
            "done": sv.done, "why": sv.st["why"] or None,
            "pose_pairs": len(sv.pairs_m), "saved": list(self.saved)}

    def take(self, t: float, extra: dict[str, Any]) -> SurveyResult:
        """The products now (loop thread: the maps are copied)."""
        sv = self.surveyor
        outcome = "complete" if sv.done else ("exploring" if self.exploring else "stopped")
        return sv.result(t_end=t - self.t0, outcome=outcome, why=sv.st["why"] or outcome,
                         extra={"drive": self.drive, **extra})


def check_name(name: Any) -> str:
    """A survey's file name: lower-case letters, digits, ``-`` and ``_`` (no path)."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError("name: 1 to 64 of a-z, 0-9, '-', '_' (starting with a letter or "
                         f"digit), got {name!r}")
    return name


def save(res: SurveyResult, folder: Path, name: str) -> list[Path]:
    """Write the products as ``folder/name.*``; an existing survey of that name is kept
    (FileExistsError)."""
    folder.mkdir(parents=True, exist_ok=True)
    prefix = folder / name
    if any(folder.glob(f"{name}.*")):
        raise FileExistsError(f"a survey named {name!r} exists already in {folder}")
    paths = write_products(res, prefix)
    rep = prefix.with_name(name + ".json")
    rep.write_text(json.dumps(res.report, indent=1))
    return [*paths, rep]
