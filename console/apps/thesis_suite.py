"""``usv-console suite thesis``: the six chapter-7 scenarios in both profiles, side by side
(issue 19; docs/thesis-comparison.md).

Each scenario runs once in the ``thesis`` profile (the thesis' own system) and once in the
``default`` profile (ours), with the same seed. The table says, per run, what chapter 7
reports for its experiment: the outcome, the time, the closest approach, how many re-plans
and what triggered each (ch. 6.7), and on which side a moving obstacle was passed. With
``--figures DIR`` every run is recorded and its report figures (``usv-console report``) are
written to ``DIR/<scenario>-<profile>/``.
"""

from __future__ import annotations

import concurrent.futures as cf
import sys
from pathlib import Path
from typing import Any

THESIS_SCENARIOS = (
    "thesis-7.2-sim-obstacle",
    "thesis-7.3-static",
    "thesis-7.4-thin-moving",
    "thesis-7.5.1-crossing",
    "thesis-7.5.2-head-on",
    "thesis-7.6-virtual",
)
PROFILE_ORDER = ("thesis", "default")
ENCOUNTER = {"thesis-7.5.1-crossing": "crossing_give_way", "thesis-7.5.2-head-on": "head_on"}
"""The encounter each dynamic experiment is meant to create (others: the type seen)."""


def _passing(res: Any, name: str) -> str:
    """How the first moving obstacle was passed (the COLREGS scorer's first geometric reason:
    crossed ahead / passed astern / port to port ...), or "" without one."""
    from console.apps.suite import score_trace

    if not any(h.startswith("obs0_") for h in res.trace_header):
        return ""
    s = score_trace(res.trace_header, res.trace_rows, ENCOUNTER.get(name), report=res.report)
    if not s["encounters"]:
        return ""
    for r in s["encounters"][0]["reasons"]:
        if any(w in r for w in ("ahead", "astern", "port to", "starboard to")):
            return r
    return s["encounters"][0]["reasons"][0] if s["encounters"][0]["reasons"] else ""


def run_one(name: str, profile: str, seed: int, figures: str | None = None) -> dict[str, Any]:
    """One scenario in one profile: the row of the table (plain data)."""
    from console.apps.runner import run_scenario
    from console.missions.scenario import load_scenario

    sc = load_scenario(name, profile=profile)
    rec = None
    if figures:
        d = Path(figures)
        d.mkdir(parents=True, exist_ok=True)
        rec = d / f"{name}-{profile}.mcap"
    res = run_scenario(sc, seed=seed, record=rec)
    r = res.report
    row: dict[str, Any] = {
        "scenario": name, "profile": profile, "seed": seed, "outcome": r["outcome"],
        "time_s": r["time_s"], "min_clearance_m": r["min_clearance_m"],
        "path_length_m": r["path_length_m"], "replans": r["replans"],
        "triggers": [x["trigger"] for x in r["replan_triggers"]],
        "first_replan_s": r["replan_triggers"][0]["t"] if r["replan_triggers"] else None,
        "dw_no_admissible_ticks": r["dw_no_admissible_ticks"],
        "passing": _passing(res, name),
    }
    if rec is not None:
        from console.recording.report import write_report

        out = Path(figures) / f"{name}-{profile}"
        write_report(rec, out)
        row["figures"] = str(out)
    return row


def run_thesis(*, seed: int = 0, jobs: int = 1, figures: str | None = None,
               scenarios: tuple[str, ...] | None = None,
               progress: bool = True) -> dict[str, Any]:
    """Every scenario (default: :data:`THESIS_SCENARIOS`) in both profiles; ``jobs`` > 1 runs
    them in a process pool."""
    names = THESIS_SCENARIOS if scenarios is None else scenarios
    work = [(n, p) for n in names for p in PROFILE_ORDER]
    rows: list[dict[str, Any] | None] = [None] * len(work)

    def say(i: int) -> None:
        if progress:
            print(f"\rsuite thesis: {i}/{len(work)} runs", end="", file=sys.stderr, flush=True)

    say(0)
    if jobs <= 1:
        for i, (n, p) in enumerate(work):
            rows[i] = run_one(n, p, seed, figures)
            say(i + 1)
    else:
        with cf.ProcessPoolExecutor(max_workers=min(jobs, len(work))) as pool:
            futs = {pool.submit(run_one, n, p, seed, figures): i for i, (n, p) in enumerate(work)}
            for done, fut in enumerate(cf.as_completed(futs), 1):
                rows[futs[fut]] = fut.result()
                say(done)
    if progress:
        print(file=sys.stderr)
    return {"suite": "thesis", "seed": seed, "profiles": list(PROFILE_ORDER),
            "runs": [r for r in rows if r is not None]}


def thesis_table(rep: dict[str, Any]) -> str:
    """The runs as a Markdown table, the two profiles of a scenario on neighbouring rows."""
    head = ("| scenario | profile | outcome | time [s] | min clearance [m] | re-plans (trigger) "
            "| moving obstacle passed |")
    lines = [head, "| --- | --- | --- | ---: | ---: | --- | --- |"]
    for r in rep["runs"]:
        trig = ", ".join(r["triggers"]) if r["triggers"] else "-"
        lines.append(f"| {r['scenario'].removeprefix('thesis-')} | {r['profile']} | {r['outcome']} "
                     f"| {r['time_s']:.1f} | {r['min_clearance_m']:.2f} | {r['replans']} ({trig}) "
                     f"| {r['passing'] or '-'} |")
    return "\n".join(lines)


def is_thesis_suite(args: Any) -> bool:
    """``usv-console suite thesis`` (not a directory or file of that name)."""
    return getattr(args, "suite", None) == "thesis" and not Path(args.suite).exists()


def main(args: Any) -> int:
    """``usv-console suite thesis [--seed N] [--jobs N] [--figures DIR] [--report FILE]``
    (dispatched by ``console.cli``: the suite module scores, this one only calls it)."""
    import json

    from console.errors import CLIError

    if args.jobs < 1:
        raise CLIError("--jobs must be >= 1")
    if args.seed < 0:
        raise CLIError("--seed must be >= 0")
    unused = [opt for opt, v in (("--seeds", args.seeds), ("--config", args.config),
                                 ("--traces", args.traces), ("--small", args.small),
                                 ("--compare", args.compare), ("--start", args.start),
                                 ("--until-clear", args.until_clear), ("--dask", args.dask)) if v]
    if unused:
        raise CLIError(f"suite thesis takes --seed, --jobs, --figures and --report; not "
                       f"{', '.join(unused)} (the profiles are what it compares)")
    rep = run_thesis(seed=args.seed, jobs=args.jobs, figures=args.figures)
    print(thesis_table(rep), file=sys.stderr)
    from console.apps.runner import emit_report

    return emit_report(args.report, json.dumps(rep, indent=2))
