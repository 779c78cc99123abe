"""The Qualisys <-> map frame chain end to end (thesis 5.1.3-5.1.4, issue 19 item 5): a QTM
whose lab frame is 30° and 2 m off the map, pose pairs from a survey, the grid-search
alignment, and the hardware path's conversion giving the map pose within 2 cm."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from console.config import HardwareConfig, config_from_dict
from console.gnc.frames import Alignment, align_grid_search, apply
from console.missions.scenario import scenario_from_dict

FRAME = (1.2, -1.6, math.radians(30.0))  # 2.0 m and 30° off the map frame
OPEN = {
    "name": "frame-chain", "time_limit_s": 600.0, "map": {"builtin": "mclab"},
    "start": {"pose": [5.0, 3.0, 0.0]}, "goal": {"position": [12.0, 3.0]},
}


def _wait(cond, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v is not None and v is not False:
            return v
        time.sleep(0.01)
    raise AssertionError(f"timeout waiting for {what}")


@pytest.mark.slow
def test_qtm_30_degrees_and_2_m_off_gives_the_map_pose_within_2_cm_after_alignment():
    from console.apps.align import pose_pairs
    from console.gnc.control import ThrustAllocator
    from console.io.hardware import MocapDevice
    from console.io.qualisys import QualisysClient
    from console.io.thrusters import ThrusterLink
    from sim.emulators.world import EmulatedWorld

    sc = scenario_from_dict(OPEN)
    alloc = ThrustAllocator(sc.config.vessel)
    with EmulatedWorld(sc, seed=5, qtm_frame=FRAME) as world:
        host, port = world.qtm_address
        cli = QualisysClient(host, port, sc.config.hardware.qtm_body, reconnect_s=0.2).start()
        try:
            # survey: drive the vessel (the real thruster link) and pair every lab-frame
            # sample with the map-frame pose of the same moment
            t_src, src, t_tru, tru = [], [], [], []
            with ThrusterLink(world.thrusters_port) as link:
                t0 = time.monotonic()
                prev = world.truth()
                while time.monotonic() - t0 < 11.0:
                    leg = int((time.monotonic() - t0) // 3.0)
                    if leg < 3:
                        tau = [(6.0, 0.0, 0.0), (0.0, 6.0, 0.0), (-4.0, 3.0, 0.0)][leg]
                    else:
                        # brake to a stop: the check below then measures the frame chain,
                        # not how late a loaded machine reads the truth after a sample
                        now = world.truth()
                        dt = now["t"] - prev["t"]
                        v = (now["eta"][:2] - prev["eta"][:2]) / dt if dt > 0 else np.zeros(2)
                        c, sn = math.cos(now["eta"][2]), math.sin(now["eta"][2])
                        f = -30.0 * v
                        tau = (c * f[0] + sn * f[1], -sn * f[0] + c * f[1], 0.0)
                        prev = now
                    link.send_thrust(alloc.allocate(np.asarray(tau, float)))
                    for smp in cli.drain():
                        if smp.pose is not None:  # QTM's own timestamp: the simulated time
                            t_src.append(smp.t_qtm_s)
                            src.append(np.asarray(smp.pose, float))
                    tr = world.truth()
                    t_tru.append(tr["t"])
                    tru.append(tr["eta"].copy())
                    time.sleep(0.01)
                link.send_thrust(np.zeros(3))
            # pairs at the same moments (the survey's pairing, console.apps.align)
            src, dst = pose_pairs(np.array(t_src), np.array(src), np.array(t_tru), np.array(tru))
            assert len(src) > 100, len(src)
            assert np.ptp(dst[:, 0]) > 0.3 and np.ptp(dst[:, 1]) > 0.3  # it moved, in 2-D
            # unaligned, the QTM pose is metres off
            assert np.min(np.hypot(*(src[:, :2] - dst[:, :2]).T)) > 1.0
            a = align_grid_search(src[:, :2], dst[:, :2])
            assert abs(a.rotation_rad - FRAME[2]) < 0.005
            assert np.hypot(*(a.offset - np.array(FRAME[:2]))) < 0.02
            # the hardware path with the alignment: map poses within 2 cm
            hw = HardwareConfig(mocap_to_world=(float(a.offset[0]), float(a.offset[1]),
                                                float(a.rotation_rad)))
            import threading

            dev = MocapDevice(f"{host}:{port}", hw, threading.Event())
            dev.start()
            try:
                errs = []
                t1 = time.monotonic()
                while time.monotonic() - t1 < 2.0:
                    dev.poll()
                    if dev.latest is not None:
                        tr = world.truth()["eta"]
                        errs.append(float(np.hypot(*(dev.latest[1][:2] - tr[:2]))))
                        hd = abs(math.remainder(dev.latest[1][2] - tr[2], 2 * math.pi))
                        assert hd < math.radians(1.0), hd
                    time.sleep(0.02)
            finally:
                dev.stop()
            print(f"frame chain: {len(src)} pairs, rotation error "
                  f"{math.degrees(a.rotation_rad - FRAME[2]):+.3f} deg, offset error "
                  f"{100 * np.hypot(*(a.offset - np.array(FRAME[:2]))):.2f} cm, hardware path "
                  f"max {100 * max(errs):.2f} cm over {len(errs)} samples")
            assert len(errs) > 20 and max(errs) < 0.02, (len(errs), max(errs) if errs else None)
        finally:
            cli.stop()


def test_align_command_finds_the_logged_frame_from_a_recording(tmp_path, capsys):
    """A simulated run recorded with hardware.mocap_to_world = F: /pose/mocap is in the map
    frame, so the lab-frame track is F^-1 of it and the alignment to /pose/truth is F again
    (the command composes the recording's own alignment)."""
    from console.apps.runner import run_scenario
    from console.cli import main
    from console.config import load_config

    sc = scenario_from_dict({**OPEN, "time_limit_s": 25.0,
                             "config": {"hardware": {"mocap_to_world": list(FRAME)}}})
    log = tmp_path / "survey.mcap"
    run_scenario(sc, seed=2, record=log)
    out = tmp_path / "mclab.mocap.toml"
    assert main(["align", str(log), "--reference", "truth", "--out", str(out)]) == 0
    cfg = load_config(out)
    got = cfg.hardware.mocap_to_world
    assert abs(got[2] - FRAME[2]) < 0.005
    assert math.hypot(got[0] - FRAME[0], got[1] - FRAME[1]) < 0.02
    err = capsys.readouterr().err
    assert "rotation 30.0" in err or "rotation 29.9" in err or "rotation 30.1" in err, err
    # the reference may be missing (a hardware run has no truth): one clear line, exit 2
    assert main(["align", str(log), "--reference", "slam"]) in (0, 2)


def test_align_refuses_a_recording_that_cannot_give_an_alignment(tmp_path, capsys):
    from console.apps.runner import run_scenario
    from console.cli import main

    # the vessel never moves: the rotation is not observable
    sc = scenario_from_dict({**OPEN, "time_limit_s": 4.0, "goal": {"position": [5.05, 3.0]}})
    log = tmp_path / "still.mcap"
    run_scenario(sc, seed=0, record=log)
    assert main(["align", str(log), "--reference", "truth"]) == 2
    assert "drive it round the basin" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    assert main(["align", str(junk)]) == 2
    assert "junk.mcap" in capsys.readouterr().err


def test_pose_pairs_interpolate_and_skip_gaps():
    from console.apps.align import pose_pairs

    t_r = np.array([0.0, 0.05, 0.1, 0.15, 1.0, 1.05])
    ref = np.stack([t_r, 2 * t_r, np.full(6, math.pi - 0.01)], 1)
    ref[3, 2] = -math.pi + 0.01  # the heading wraps between samples
    t_s = np.array([0.025, 0.125, 0.5, 1.025, 2.0])
    s, r = pose_pairs(t_s, np.zeros((5, 3)), t_r, ref)
    assert len(s) == 3  # 0.5 lies in a 0.85 s gap, 2.0 beyond the end
    assert r[0, 0] == pytest.approx(0.025) and r[1, 1] == pytest.approx(0.25)
    assert abs(math.remainder(r[1, 2] - math.pi, 2 * math.pi)) < 0.011  # unwrapped, not 0


def test_emulator_frame_and_alignment_are_inverse():
    # the emulator publishes R(-dpsi)(eta - d); mocap_to_world = F brings it back
    from console.gnc.frames import invert

    eta = np.array([[4.0, 2.0, 0.3], [10.0, 5.0, -2.9]])
    f = Alignment(FRAME[2], np.array(FRAME[:2]))
    back = apply(f, apply(invert(f), eta))
    assert np.allclose(back[:, :2], eta[:, :2]) and np.allclose(
        np.remainder(back[:, 2] - eta[:, 2] + math.pi, 2 * math.pi) - math.pi, 0.0)
    assert config_from_dict({"hardware": {"mocap_to_world": list(FRAME)}}).hardware.mocap_to_world \
        == FRAME
