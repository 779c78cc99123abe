"""``usv-console align LOG.mcap``: the Qualisys lab frame -> map frame transform from a
recording's pose pairs (thesis 5.1.3-5.1.4, eq. 5.5; issue 19 item 5).

The thesis' map-generation phase drives the vessel round the basin while Hector SLAM builds
the map and Qualisys tracks the vessel; the off-line grid search (``console.gnc.frames``)
then finds the rotation and offset that bring the Qualisys track onto the SLAM track — the
map frame. This command does that on a recording: the motion-capture poses (``/pose/mocap``,
taken back to the lab frame through the recording's own ``hardware.mocap_to_world``, so a
survey made with an earlier alignment still works) paired with the reference poses
(``/pose/slam`` by default; ``/pose/truth`` for simulated runs) at the same moments, and
writes a configuration file to pass with ``--config``::

    [hardware]
    mocap_to_world = [dx, dy, dpsi]

Put it beside the map (``--out MAP.mocap.toml``): it belongs to that map, not to a run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

MIN_PAIRS = 20
MIN_SPAN_M = 0.5
"""The pairs must spread this far (the rotation is not observable from one spot)."""
MAX_GAP_S = 0.1
"""A mocap sample is paired only where the reference has samples this close on both sides."""
WARN_ERROR_M = 0.05


class AlignError(ValueError):
    """A recording that cannot give an alignment (one line, for the CLI)."""


def pose_pairs(t_src: np.ndarray, src: np.ndarray, t_ref: np.ndarray, ref: np.ndarray,
               max_gap_s: float = MAX_GAP_S) -> tuple[np.ndarray, np.ndarray]:
    """(src (n, 3), ref (n, 3)) at the source's moments: the reference interpolated linearly
    (heading unwrapped) where it has samples within ``max_gap_s`` before and after."""
    ok_s = np.all(np.isfinite(src), axis=1)
    ok_r = np.all(np.isfinite(ref), axis=1)
    t_src, src = t_src[ok_s], src[ok_s]
    t_ref, ref = t_ref[ok_r], ref[ok_r]
    if len(t_ref) < 2 or len(t_src) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    order = np.argsort(t_ref, kind="stable")
    t_ref, ref = t_ref[order], ref[order]
    j = np.searchsorted(t_ref, t_src)
    inside = (j > 0) & (j < len(t_ref))
    jj = np.clip(j, 1, len(t_ref) - 1)
    near = inside & (t_src - t_ref[jj - 1] <= max_gap_s) & (t_ref[jj] - t_src <= max_gap_s)
    psi = np.unwrap(ref[:, 2])
    out = np.stack([np.interp(t_src, t_ref, ref[:, 0]), np.interp(t_src, t_ref, ref[:, 1]),
                    np.interp(t_src, t_ref, psi)], axis=1)
    return src[near], out[near]


def align_log(path: str | Path, reference: str = "slam", step_rad: float = 0.005) -> dict[str, Any]:
    """The alignment of one recording: ``mocap_to_world`` and how well it fits."""
    from console.gnc.frames import Alignment, apply, fit_poses, invert
    from console.recording.reader import LogError, McapLog

    try:
        log = McapLog(path)
        cfg = log.config()
        t_m, p_m = log.poses("/pose/mocap")
        t_r, p_r = log.poses(f"/pose/{reference}")
    except (LogError, OSError) as e:
        raise AlignError(f"{path}: {e}") from None
    if len(t_m) == 0:
        raise AlignError(f"{path}: no /pose/mocap in the recording")
    if len(t_r) == 0:
        raise AlignError(f"{path}: no /pose/{reference} in the recording (--reference slam|truth)")
    old = cfg.hardware.mocap_to_world
    lab = apply(invert(Alignment(float(old[2]), np.asarray(old[:2], float))), p_m)
    src, ref = pose_pairs(t_m, lab, t_r, p_r)
    if len(src) < MIN_PAIRS:
        raise AlignError(f"{path}: only {len(src)} mocap/{reference} pose pairs at the same "
                         f"moments (need {MIN_PAIRS})")
    span = float(np.max(np.ptp(ref[:, :2], axis=0)))
    if span < MIN_SPAN_M:
        raise AlignError(f"{path}: the vessel moved only {span:.2f} m; drive it round the "
                         f"basin (at least {MIN_SPAN_M} m) so the rotation can be found")
    _, fit = fit_poses(src, ref, step_rad=step_rad)
    return {"log": str(path), "reference": reference, **fit}


def config_text(res: dict[str, Any]) -> str:
    dx, dy, dpsi = res["mocap_to_world"]
    return (f"# usv-console align {res['log']} (reference /pose/{res['reference']}):\n"
            f"# the Qualisys lab frame -> the map frame (thesis 5.1.3, eq. 5.5); {res['pairs']} "
            f"pose pairs over {res['span_m']:.1f} m,\n# mean |error| {res['mean_abs_error_m']:.4f} m "
            f"per axis, max {res['max_error_m']:.4f} m, heading {res['heading_error_deg']['mean']:+.2f}"
            f" deg mean. Use with --config.\n"
            f"[hardware]\nmocap_to_world = [{dx:.6f}, {dy:.6f}, {dpsi:.8f}]  # dx, dy [m], dpsi [rad]"
            f" = {res['rotation_deg']:.3f} deg\n")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "align", help="Qualisys -> map frame alignment from a recording (thesis 5.1.3)",
        description="Find hardware.mocap_to_world from a recording's /pose/mocap and a "
                    "map-frame reference (the SLAM pose of the map-generation run).")
    p.add_argument("log", help="an MCAP recording (usv-console run/serve --record)")
    p.add_argument("--reference", choices=["slam", "truth"], default="slam",
                   help="the map-frame poses to align to (default slam; truth: simulated runs)")
    p.add_argument("--out", default=None, metavar="FILE.toml",
                   help="write the [hardware] configuration here (default: print it); put it "
                        "beside the map")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    from console.errors import CLIError

    try:
        res = align_log(args.log, args.reference)
    except AlignError as e:
        raise CLIError(str(e)) from None
    text = config_text(res)
    print(f"align: {res['pairs']} pairs, rotation {res['rotation_deg']:.3f} deg, offset "
          f"({res['mocap_to_world'][0]:.3f}, {res['mocap_to_world'][1]:.3f}) m, mean |error| "
          f"{res['mean_abs_error_m']:.4f} m", file=sys.stderr)
    if res["mean_abs_error_m"] > WARN_ERROR_M:
        print(f"align: warning: the fit is poor (mean |error| {res['mean_abs_error_m']:.3f} m "
              f"> {WARN_ERROR_M} m): the tracks may not be of the same run", file=sys.stderr)
    if args.out:
        p = Path(args.out)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
        print(f"-> {p}", file=sys.stderr)
    else:
        print(text, end="")
    return 0
