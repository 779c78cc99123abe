"""Parameter sweeps (issue #9, item 4): ``usv-console sweep SPEC.toml``.

A sweep runs every *setting* of some configuration parameters on every scenario and seed of
a spec, in parallel, and writes one table row per run plus the best setting per objective.

Spec (TOML)::

    scenarios = ["thesis-7.5.1-crossing", "thesis-7.6-virtual"]   # built-in names or files
    seeds = [1, 2]
    time_limit_s = 60.0          # optional: cut every scenario's time limit to this
    record_dir = "runs"          # optional: record every run to DIR/run-NNNN.mcap

    [config]                     # optional: overrides for every run (a config file's tables)
    dw = { preset = "experiments" }

    [grid]                       # the full grid over dotted config keys ...
    "dw.alpha" = [0.15, 0.25, 0.4]
    "dw.gamma" = [30.0, 52.0]

    # ... or a random search instead of [grid]:
    # [random]
    # samples = 20
    # seed = 0
    # "dw.alpha" = [0.1, 0.5]              # uniform in [lo, hi] (integers: lo..hi)
    # "dw.beta1" = { log = [50.0, 400.0] } # log-uniform
    # "planner.neighbours" = { choice = [8, 16, 32] }

    [objectives]
    fastest = { minimize = "time_s", require = ["reached_goal", "no collision"] }
    safest = { maximize = "min_clearance_m", require = ["reached_goal"] }
    # shorthand: time_s = "min"

A setting's objective value is the mean of the metric over its runs (all scenarios x seeds);
a setting is feasible for an objective when every one of its runs meets every ``require``
(``reached_goal``, ``not collided`` / ``no collision``, or ``METRIC <op> NUMBER``).

Execution: one ``concurrent.futures`` executor serves both cases — a
``ProcessPoolExecutor(--jobs N)`` on this machine (default), or a Dask cluster's
``distributed.Client(ADDRESS).get_executor()`` with ``--dask tcp://HOST:PORT`` (the optional
extra ``usv-console[dask]``; every worker needs this package installed).  Each run is
:func:`run_one` of a plain dict, so it pickles by reference to this module.

Output: the table (``--out``, CSV by default; ``.parquet`` needs pyarrow) with the run's
settings and report (DESIGN.md §5 ``run`` report fields, flattened), and ``STEM.best.json``
next to it with the best setting of each objective.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import re
import sys
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable

from console.config import ConfigError, parse_toml

__all__ = ["Objective", "SweepError", "SweepSpec", "add_parser", "best_settings", "load_spec",
           "main", "make_tasks", "run_one", "run_sweep", "write_table"]

METRICS = ("outcome", "reached_goal", "collided", "min_clearance_m", "time_s", "path_length_m",
           "planned_path_length_m", "replans", "dw_no_admissible_ticks", "failsafe_stops",
           "goal_error_m", "wall_s", "realtime_factor")
"""Report fields copied into the table (plus ``loop_ms.p50``/``p99``, ``pose_error_rms_m``)."""

_TOP_KEYS = {"scenarios", "seeds", "time_limit_s", "record_dir", "config", "grid", "random",
             "objectives"}


class SweepError(ValueError):
    """A bad spec or a sweep that cannot run; the message says why (one line)."""


# ------------------------------------------------------------------------------ spec
_REQ = re.compile(r"^\s*(?P<metric>[A-Za-z_][\w.]*)\s*(?P<op><=|>=|==|!=|<|>)\s*(?P<v>[-+0-9.eE]+)\s*$")
_OPS: dict[str, Callable[[float, float], bool]] = {
    "<": lambda a, b: a < b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b,
    ">=": lambda a, b: a >= b, "==": lambda a, b: a == b, "!=": lambda a, b: a != b}


@dataclass(frozen=True)
class Objective:
    name: str
    metric: str
    direction: str                     # "min" | "max"
    require: tuple[str, ...] = ()

    def feasible(self, row: dict[str, Any]) -> bool:
        return all(_meets(row, r) for r in self.require)


def _meets(row: dict[str, Any], req: str) -> bool:
    r = req.strip()
    if r in ("no collision", "no collisions"):
        r = "not collided"
    neg = r.startswith("not ")
    if neg:
        r = r[4:].strip()
    m = _REQ.match(r)
    if m:
        v = row.get(m["metric"])
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
            and _OPS[m["op"]](float(v), float(m["v"]))
    else:
        v = row.get(r)
        ok = bool(v) and v not in ("False", "false", "0")
    return (not ok) if neg else ok


def _check_requirement(req: Any, where: str) -> str:
    if not isinstance(req, str) or not req.strip():
        raise SweepError(f"{where}: a requirement is a string like 'reached_goal', "
                         "'no collision' or 'min_clearance_m >= 0.2'")
    r = req.strip()
    r = "collided" if r in ("no collision", "no collisions") else r
    r = r[4:].strip() if r.startswith("not ") else r
    name = _REQ.match(r)["metric"] if _REQ.match(r) else r
    if not re.fullmatch(r"[A-Za-z_][\w.]*", name):
        raise SweepError(f"{where}: cannot read requirement {req!r}")
    return req


@dataclass(frozen=True)
class SweepSpec:
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    settings: tuple[dict[str, Any], ...]
    """Every parameter setting (dotted key -> value), in run order."""
    params: tuple[str, ...]
    objectives: tuple[Objective, ...]
    mode: str = "grid"                 # "grid" | "random"
    time_limit_s: float | None = None
    config: dict[str, Any] = field(default_factory=dict)
    record_dir: str | None = None
    source: str = "<dict>"

    @property
    def n_runs(self) -> int:
        return len(self.settings) * len(self.scenarios) * len(self.seeds)


def _nested(dotted: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in dotted.items():
        parts = k.split(".")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
            if not isinstance(d, dict):
                raise SweepError(f"parameter {k!r} clashes with another one")
        d[parts[-1]] = v
    return out


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _random_settings(tab: dict[str, Any], src: str) -> tuple[list[dict[str, Any]], list[str]]:
    import random

    tab = dict(tab)
    n = tab.pop("samples", None)
    seed = tab.pop("seed", 0)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"{src}: [random] samples must be an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise SweepError(f"{src}: [random] seed must be an integer")
    if not tab:
        raise SweepError(f"{src}: [random] names no parameter")
    rng = random.Random(seed)
    draws: list[Callable[[], Any]] = []
    names = list(tab)
    for k in names:
        v = tab[k]
        where = f"{src}: [random] {k!r}"
        if isinstance(v, dict) and set(v) == {"choice"} and isinstance(v["choice"], list) and v["choice"]:
            ch = list(v["choice"])
            draws.append(lambda ch=ch: rng.choice(ch))
        elif isinstance(v, dict) and set(v) == {"log"}:
            lo, hi = _range(v["log"], where)
            if lo <= 0:
                raise SweepError(f"{where}: a log range needs lo > 0")
            draws.append(lambda lo=lo, hi=hi: math.exp(rng.uniform(math.log(lo), math.log(hi))))
        elif isinstance(v, list):
            lo, hi = _range(v, where)
            if all(isinstance(x, int) and not isinstance(x, bool) for x in v):
                draws.append(lambda lo=int(lo), hi=int(hi): rng.randint(lo, hi))
            else:
                draws.append(lambda lo=lo, hi=hi: rng.uniform(lo, hi))
        else:
            raise SweepError(f"{where}: expected [lo, hi], {{log = [lo, hi]}} or {{choice = [...]}}")
    settings = []
    for _ in range(n):
        s = {k: d() for k, d in zip(names, draws)}
        settings.append({k: round(v, 6) if isinstance(v, float) else v for k, v in s.items()})
    return settings, names


def _range(v: Any, where: str) -> tuple[float, float]:
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and
                                                        not isinstance(x, bool) for x in v)):
        raise SweepError(f"{where}: a range is [lo, hi] of two numbers")
    lo, hi = float(v[0]), float(v[1])
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
        raise SweepError(f"{where}: needs finite lo <= hi")
    return lo, hi


def spec_from_dict(d: dict[str, Any], *, source: str = "<dict>", base_dir: Path | None = None
                   ) -> SweepSpec:
    """Validate a parsed spec (see the module docstring); every error names the key."""
    from console.config import config_from_dict

    src = source
    unknown = set(d) - _TOP_KEYS
    if unknown:
        raise SweepError(f"{src}: unknown key(s) {', '.join(sorted(unknown))} "
                         f"(known: {', '.join(sorted(_TOP_KEYS))})")
    sc = d.get("scenarios")
    if not (isinstance(sc, list) and sc and all(isinstance(s, str) and s for s in sc)):
        raise SweepError(f"{src}: scenarios must be a non-empty list of names or files")
    if base_dir is not None:
        sc = [str(base_dir / s) if s.endswith(".toml") and not Path(s).is_absolute() else s for s in sc]
    seeds = d.get("seeds", [0])
    if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                       and s >= 0 for s in seeds)):
        raise SweepError(f"{src}: seeds must be a non-empty list of integers >= 0")
    tl = d.get("time_limit_s")
    if tl is not None and (isinstance(tl, bool) or not isinstance(tl, (int, float)) or not tl > 0):
        raise SweepError(f"{src}: time_limit_s must be a number > 0")
    base_cfg = d.get("config", {})
    if not isinstance(base_cfg, dict):
        raise SweepError(f"{src}: [config] must be a table")
    rec = d.get("record_dir")
    if rec is not None and not isinstance(rec, str):
        raise SweepError(f"{src}: record_dir must be a path")
    if rec is not None and base_dir is not None and not Path(rec).is_absolute():
        rec = str(base_dir / rec)
    if ("grid" in d) == ("random" in d):
        raise SweepError(f"{src}: give exactly one of [grid] or [random]")
    if "grid" in d:
        g = d["grid"]
        if not isinstance(g, dict) or not g:
            raise SweepError(f"{src}: [grid] must name at least one parameter")
        for k, v in g.items():
            if not isinstance(v, list) or not v:
                raise SweepError(f"{src}: [grid] {k!r} must be a non-empty list of values")
        names = list(g)
        settings = [dict(zip(names, combo)) for combo in itertools.product(*(g[k] for k in names))]
        mode = "grid"
    else:
        if not isinstance(d["random"], dict):
            raise SweepError(f"{src}: [random] must be a table")
        settings, names = _random_settings(d["random"], src)
        mode = "random"
    # every parameter is a real config key with a valid value: build each setting's config once
    for s in settings:
        try:
            config_from_dict(_merge(base_cfg, _nested(s)))
        except (ConfigError, SweepError) as e:
            raise SweepError(f"{src}: setting {s}: {e}") from None
    objectives = []
    obj = d.get("objectives", {})
    if not isinstance(obj, dict):
        raise SweepError(f"{src}: [objectives] must be a table")
    for name, v in obj.items():
        where = f"{src}: objective {name!r}"
        if isinstance(v, str):
            if v not in ("min", "max", "minimize", "maximize"):
                raise SweepError(f"{where}: expected 'min' or 'max', got {v!r}")
            objectives.append(Objective(name, name, "min" if v.startswith("min") else "max"))
            continue
        if not isinstance(v, dict):
            raise SweepError(f"{where}: expected 'min'/'max' or a table")
        extra = set(v) - {"minimize", "maximize", "require"}
        if extra or ("minimize" in v) == ("maximize" in v):
            raise SweepError(f"{where}: needs exactly one of minimize / maximize (and optional require)")
        metric = v.get("minimize") or v.get("maximize")
        if not isinstance(metric, str):
            raise SweepError(f"{where}: the metric is a report field name")
        req = v.get("require", [])
        if isinstance(req, str):
            req = [req]
        if not isinstance(req, list):
            raise SweepError(f"{where}: require must be a list of strings")
        objectives.append(Objective(name, metric, "min" if "minimize" in v else "max",
                                    tuple(_check_requirement(r, where) for r in req)))
    return SweepSpec(scenarios=tuple(sc), seeds=tuple(int(s) for s in seeds),
                     settings=tuple(settings), params=tuple(names), objectives=tuple(objectives),
                     mode=mode, time_limit_s=None if tl is None else float(tl),
                     config=dict(base_cfg), record_dir=rec, source=src)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file; scenario files and record_dir are relative to it."""
    p = Path(path)
    try:
        data = parse_toml(p.read_text(encoding="utf-8"), str(p))
    except FileNotFoundError:
        raise SweepError(f"sweep spec not found: {p}") from None
    except OSError as e:
        raise SweepError(f"cannot read {p}: {e.strerror}") from None
    except ConfigError as e:
        raise SweepError(str(e)) from None
    return spec_from_dict(data, source=str(p), base_dir=p.parent)


# ------------------------------------------------------------------------------ one run
def make_tasks(spec: SweepSpec) -> list[dict[str, Any]]:
    """One plain, picklable dict per run: setting x scenario x seed, in a fixed order."""
    tasks = []
    k = 0
    for si, s in enumerate(spec.settings):
        for sc in spec.scenarios:
            for seed in spec.seeds:
                rec = None
                if spec.record_dir:
                    rec = str(Path(spec.record_dir) / f"run-{k:04d}.mcap")
                tasks.append({"run": k, "setting": si, "scenario": sc, "seed": seed,
                              "params": dict(s), "config": spec.config,
                              "time_limit_s": spec.time_limit_s, "record": rec})
                k += 1
    return tasks


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Run one task of :func:`make_tasks` (in a worker process) and return its table row."""
    from console.config import config_from_dict
    from console.apps.runner import run_scenario
    from console.missions.scenario import load_scenario

    row: dict[str, Any] = {"run": task["run"], "setting": task["setting"],
                           "scenario": task["scenario"], "seed": task["seed"]}
    for k, v in task["params"].items():
        row[k] = v
    t0 = time.perf_counter()
    try:
        sc = load_scenario(task["scenario"])
        cfg = config_from_dict(_merge(task.get("config") or {}, _nested(task["params"])), sc.config)
        tl = task.get("time_limit_s")
        sc = replace(sc, config=cfg, time_limit_s=min(sc.time_limit_s, tl) if tl else sc.time_limit_s)
        rec = task.get("record")
        if rec:
            Path(rec).parent.mkdir(parents=True, exist_ok=True)
        rep = run_scenario(sc, seed=task["seed"], config=cfg, record=rec).report
        row["scenario"] = rep.get("scenario", row["scenario"])
        for k in METRICS:
            row[k] = rep.get(k)
        lm = rep.get("loop_ms") or {}
        row["loop_ms.p50"] = lm.get("p50")
        row["loop_ms.p99"] = lm.get("p99")
        row["pose_error_rms_m"] = (rep.get("pose_error_m") or {}).get("rms")
        if rec:
            row["record"] = rec
        row["error"] = ""
    except Exception as e:  # noqa: BLE001 - one failed run is a row with its error, not a dead sweep
        row["error"] = f"{type(e).__name__}: {e}"
    row["worker_pid"] = os.getpid()
    row["run_wall_s"] = round(time.perf_counter() - t0, 3)
    return row


# ------------------------------------------------------------------------------ running
class _Bar:
    """``sweep [#####.....] 3/8 runs  12 s, ETA 20 s`` on a terminal; silent otherwise."""

    def __init__(self, total: int, label: str = "sweep", stream: Any = None) -> None:
        self.total = total
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.monotonic()

    def update(self, done: int, errors: int = 0) -> None:
        if not self.enabled or self.total <= 0:
            return
        el = time.monotonic() - self.t0
        eta = el / done * (self.total - done) if done else float("nan")
        n = int(30 * done / self.total)
        err = f", {errors} failed" if errors else ""
        eta_s = f"ETA {eta:4.0f} s" if math.isfinite(eta) else "ETA    ? s"
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (30 - n)}] {done}/{self.total} runs"
                          f"{err}  {el:5.0f} s, {eta_s}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _executor(jobs: int | None, dask: str | None) -> tuple[Executor, Callable[[], None], str]:
    """The executor, how to release it, and a description of where the runs go."""
    if dask:
        try:
            from distributed import Client
        except ImportError:
            raise SweepError("--dask needs the 'distributed' package: pip install "
                             "'usv-console[dask]'") from None
        try:
            client = Client(dask, timeout="5s")
        except Exception as e:  # noqa: BLE001 - unreachable scheduler, bad address
            raise SweepError(f"cannot connect to the Dask scheduler at {dask}: {e}") from None
        n = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values())
        return client.get_executor(), client.close, f"Dask at {dask} ({n} worker threads)"
    n = jobs if jobs and jobs > 0 else (os.cpu_count() or 1)
    ex = ProcessPoolExecutor(max_workers=n)
    return ex, lambda: ex.shutdown(wait=True, cancel_futures=True), f"{n} local processes"


def _noop() -> None:
    return None


def run_sweep(spec: SweepSpec, *, jobs: int | None = None, dask: str | None = None,
              progress: bool = True, executor: Executor | None = None,
              on_row: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Run every task of ``spec`` and return the rows sorted by ``run``.

    One code path for both back ends: tasks go to a ``concurrent.futures`` executor — a local
    ``ProcessPoolExecutor(jobs)`` (default: one per CPU) or, with ``dask="tcp://HOST:PORT"``,
    the Dask cluster's ``Client.get_executor()``; ``executor`` overrides both (tests)."""
    tasks = make_tasks(spec)
    release: Callable[[], None] = _noop
    if executor is None:
        executor, release, _where = _executor(jobs, dask)
    bar = _Bar(len(tasks)) if progress else None
    rows: list[dict[str, Any]] = []
    errors = 0
    try:
        futs: list[Future] = [executor.submit(run_one, t) for t in tasks]
        if bar:
            bar.update(0)
        for f in as_completed(futs):
            row = f.result()
            rows.append(row)
            errors += bool(row.get("error"))
            if on_row is not None:
                on_row(row)
            if bar:
                bar.update(len(rows), errors)
    finally:
        if bar:
            bar.close()
        release()
    rows.sort(key=lambda r: r["run"])
    return rows


# ------------------------------------------------------------------------------ results
def _columns(rows: Iterable[dict[str, Any]]) -> list[str]:
    """Every key of the rows, in first-seen order."""
    return list(dict.fromkeys(k for r in rows for k in r))


def write_table(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """CSV (any suffix but ``.parquet``) or Parquet (needs pyarrow)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    cols = _columns(rows)
    if p.suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise SweepError("a .parquet table needs pyarrow (pip install pyarrow); "
                             "or write CSV (--out FILE.csv)") from None
        data = {c: [r.get(c) for r in rows] for c in cols}
        pq.write_table(pa.table(data), p)
        return p
    with open(p, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return p


def best_settings(spec: SweepSpec, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per objective: the feasible setting with the best mean metric over its runs."""
    by_setting: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by_setting.setdefault(int(r["setting"]), []).append(r)
    out: dict[str, Any] = {}
    for ob in spec.objectives:
        cands = []
        for si, rs in sorted(by_setting.items()):
            vals = [r.get(ob.metric) for r in rs]
            ok = all(not r.get("error") for r in rs) and all(ob.feasible(r) for r in rs)
            num = [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)
                   and math.isfinite(float(v))]
            if not ok or len(num) != len(vals):
                continue
            cands.append((sum(num) / len(num), si, rs))
        entry: dict[str, Any] = {"metric": ob.metric, "direction": ob.direction,
                                 "require": list(ob.require), "feasible_settings": len(cands),
                                 "settings": len(by_setting)}
        if cands:
            cands.sort(key=lambda c: c[0] if ob.direction == "min" else -c[0])
            val, si, rs = cands[0]
            entry.update(setting=si, params=dict(spec.settings[si]), value=round(val, 6),
                         runs=len(rs), per_run={f"{r['scenario']}#{r['seed']}": r.get(ob.metric)
                                                for r in rs})
            if len(cands) > 1:
                entry["runner_up"] = {"setting": cands[1][1], "params": dict(spec.settings[cands[1][1]]),
                                      "value": round(cands[1][0], 6)}
        else:
            entry.update(setting=None, params=None, value=None,
                         reason="no setting meets every requirement in all of its runs")
        out[ob.name] = entry
    return out


def best_path(table: str | Path) -> Path:
    p = Path(table)
    return p.with_name(p.stem + ".best.json")


# ------------------------------------------------------------------------------ CLI
def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("sweep", help="grid / random search over config parameters across "
                                            "scenarios and seeds, in parallel; a table of the runs "
                                            "and the best settings per objective")
    p.add_argument("spec", metavar="SPEC.toml", help="the sweep spec (docs/replay-report-sweep.md)")
    p.add_argument("--jobs", type=int, default=None,
                   help="local worker processes (default: one per CPU)")
    p.add_argument("--dask", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask scheduler instead (extra 'usv-console[dask]')")
    p.add_argument("--out", default=None, metavar="TABLE.csv|TABLE.parquet",
                   help="the table (default: SPEC.csv next to the spec); the best settings go "
                        "to TABLE.best.json")
    p.add_argument("--dry-run", action="store_true", help="list the runs, run nothing")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    from console.errors import CLIError

    try:
        spec = load_spec(args.spec)
    except SweepError as e:
        raise CLIError(str(e)) from None
    if args.jobs is not None and args.jobs < 1:
        raise CLIError("--jobs must be >= 1")
    if args.jobs is not None and args.dask:
        raise CLIError("--jobs and --dask exclude each other (the cluster decides)")
    out = Path(args.out) if args.out else Path(args.spec).with_suffix(".csv")
    if out.suffix == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise CLIError("a .parquet table needs pyarrow (pip install pyarrow)") from None
    tasks = make_tasks(spec)
    if args.dry_run:
        for t in tasks:
            print(json.dumps({k: t[k] for k in ("run", "setting", "scenario", "seed", "params")}))
        return 0
    t0 = time.perf_counter()
    try:
        print(f"usv-console: sweep {spec.source}: {len(spec.settings)} settings x "
              f"{len(spec.scenarios)} scenarios x {len(spec.seeds)} seeds = {len(tasks)} runs on "
              f"{('Dask at ' + args.dask) if args.dask else f'{args.jobs or os.cpu_count()} local processes'}",
              file=sys.stderr, flush=True)
        rows = run_sweep(spec, jobs=args.jobs, dask=args.dask)
        write_table(rows, out)
    except SweepError as e:
        raise CLIError(str(e)) from None
    wall = time.perf_counter() - t0
    best = best_settings(spec, rows)
    doc = {"spec": spec.source, "mode": spec.mode, "runs": len(rows),
           "failed": sum(1 for r in rows if r.get("error")), "wall_s": round(wall, 2),
           "backend": f"dask {args.dask}" if args.dask else f"processes {args.jobs or os.cpu_count()}",
           "table": str(out), "objectives": best}
    bp = best_path(out)
    bp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(doc, indent=2))
    print(f"usv-console: {len(rows)} runs in {wall:.1f} s -> {out}, {bp}", file=sys.stderr)
    return 0
