"""Bad input everywhere (issue 10 items 3-4): property and fuzz tests.

* the RPLIDAR ``ScanDecoder`` and the thruster-link ``FrameDecoder`` over random and mutated
  bytes (more than 1 MB each in all): no exception, every byte accounted for, the same result
  whatever the read sizes, and back in sync within one scan (one frame) after garbage;
* the file loaders (CARMEN, MCAP, scenario, config, map) over mutated files: a result or the
  module's own error type, nothing else;
* the REST API with the runtime's loop running in real time: bad bodies, queries and paths
  get a 4xx with a reason and change nothing, nothing answers 5xx, and the loop keeps its
  rate; and schemathesis over the app's OpenAPI spec (skipped when it is not installed).

The totals (bytes, requests) are printed at the end of the module (``-s``) and recorded in
docs/reliability.md.
"""

from __future__ import annotations

import io
import json
import math
import os
import string
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from console.io.rplidar import NODE_LEN, ScanDecoder
from console.io.thrusters import MAX_PAYLOAD, FrameDecoder, encode_frame
from sim.emulators.rplidar import encode_nodes

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

TOTALS = {"rplidar_bytes": 0, "thruster_bytes": 0, "loader_inputs": 0, "requests": 0,
          "schemathesis_requests": 0}


def fuzz(n: int) -> settings:
    """Hypothesis settings of these tests: ``n`` examples, no deadline, no example database
    (nothing written into the repository)."""
    return settings(max_examples=n, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module", autouse=True)
def _print_totals():
    yield
    print("\nfuzz totals: " + json.dumps(TOTALS))


def _chunks(data: bytes, sizes: list[int]):
    i, k = 0, 0
    while i < len(data):
        n = sizes[k % len(sizes)] if sizes else len(data)
        yield data[i:i + n]
        i += n
        k += 1


# ============================================================================== RPLIDAR
def clean_revolutions(rng: np.random.Generator, n: int, jitter: float = 0.25) -> np.ndarray:
    """(n·360, 5) nodes of n revolutions with random ranges (some no-return)."""
    out = []
    for _ in range(n):
        ang = np.arange(360) + rng.uniform(-jitter, jitter, 360)
        r = rng.uniform(0.2, 6.0, 360)
        r[rng.random(360) < 0.1] = np.inf
        out.append(encode_nodes(ang, r))
    return np.concatenate(out)


def node_keys(nodes: np.ndarray) -> np.ndarray:
    """(angle q6, raw distance) per node, as the decoder reports it."""
    a = nodes.astype(np.int64)
    return np.stack([(a[:, 1] >> 1) | (a[:, 2] << 7), a[:, 3] | (a[:, 4] << 8)], 1)


def rev_keys(rev) -> np.ndarray:
    q6 = np.rint(rev.angles_deg * 64).astype(np.int64)
    raw = np.where(np.isinf(rev.ranges_m), 0, np.rint(rev.ranges_m * 4000)).astype(np.int64)
    return np.stack([q6, raw], 1)


def decode(data: bytes, sizes: list[int] | None = None):
    dec = ScanDecoder()
    revs = []
    for c in _chunks(data, sizes or []):
        revs += dec.feed(c)
    revs += dec.flush()
    TOTALS["rplidar_bytes"] += len(data)
    return dec, revs


def check_decoder(dec: ScanDecoder, revs, n_bytes: int) -> None:
    assert NODE_LEN * dec.valid_nodes + dec.skipped_bytes == n_bytes  # every byte accounted
    assert sum(r.n for r in revs) == dec.valid_nodes
    assert dec.revolutions == len(revs)
    for r in revs:
        assert r.n >= 1
        assert np.all((r.angles_deg >= 0) & (r.angles_deg < 360))
        assert np.all(r.ranges_m > 0)
        assert r.quality.dtype == np.uint8 and np.all(r.quality < 64)


@fuzz(150)
@given(data=st.binary(max_size=6000), sizes=st.lists(st.integers(1, 700), max_size=6))
def test_rplidar_random_bytes(data, sizes):
    dec, revs = decode(data, sizes)
    check_decoder(dec, revs, len(data))
    one, revs1 = decode(data)
    assert one.stats() == dec.stats()  # read sizes do not matter
    assert [r.n for r in revs1] == [r.n for r in revs]


def _mutate(rng: np.random.Generator, data: bytes, k: int, sizes: list[int] | None = None) -> bytes:
    """``k`` random mutations of ``data``; ``sizes`` (if given) gets the number of bytes each
    one damaged or added."""
    b = bytearray(data)
    for _ in range(k):
        if not b:
            break
        op = int(rng.integers(6))
        i = int(rng.integers(len(b)))
        n = 1
        if op == 0:  # bit flip
            b[i] ^= 1 << int(rng.integers(8))
        elif op == 1:  # random byte
            b[i] = int(rng.integers(256))
        elif op == 2:  # lost bytes (a truncated packet)
            n = int(rng.integers(1, 12))
            del b[i:i + n]
        elif op == 3:  # inserted garbage
            n = int(rng.integers(1, 40))
            b[i:i] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        elif op == 4:  # a burst of noise over the data
            n = int(rng.integers(1, 60))
            b[i:i + n] = rng.integers(0, 256, min(n, len(b) - i), dtype=np.uint8).tobytes()
        else:  # a repeated stretch (a re-sent buffer)
            n = int(rng.integers(1, 30))
            b[i:i] = b[i:i + n]
        if sizes is not None:
            sizes.append(n)
    return bytes(b)


@fuzz(120)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 40),
       sizes=st.lists(st.integers(1, 900), max_size=4))
def test_rplidar_mutated_stream(seed, k, sizes):
    rng = np.random.default_rng(seed)
    nodes = clean_revolutions(rng, 3)
    damaged: list[int] = []
    data = _mutate(rng, nodes.tobytes(), k, damaged)
    dec, revs = decode(data, sizes)
    check_decoder(dec, revs, len(data))
    if revs:
        got = np.concatenate([rev_keys(r) for r in revs])
        truth = {tuple(x) for x in node_keys(nodes).tolist()}
        fake = sum(tuple(x) not in truth for x in got.tolist())
        # a fake node needs a 5-byte window that touches damaged bytes and still passes the
        # start/check bits: at most one per node slot a mutation touches (a 14-byte insertion
        # once gave 2: a real node's angle bytes with garbage distance bytes, twice)
        assert fake <= sum(n // 5 + 2 for n in damaged), (fake, damaged)


@fuzz(120)
@given(garbage=st.one_of(st.binary(min_size=1, max_size=3000),
                         st.integers(1, 20000).map(lambda n: os.urandom(n))),
       seed=st.integers(0, 2**32 - 1), replace_bytes=st.booleans(),
       sizes=st.lists(st.integers(1, 2000), max_size=3))
def test_rplidar_resyncs_within_one_scan_after_garbage(garbage, seed, replace_bytes, sizes):
    rng = np.random.default_rng(seed)
    before = clean_revolutions(rng, 1).tobytes()
    if replace_bytes:  # the garbage overwrote part of the revolution before it
        before = before[:max(0, len(before) - len(garbage))]
    after = clean_revolutions(rng, 3)
    data = before + garbage + after.tobytes()
    dec, revs = decode(data, sizes)
    check_decoder(dec, revs, len(data))
    # the first scan after the garbage may be damaged; the next two are exact
    assert len(revs) >= 2
    np.testing.assert_array_equal(rev_keys(revs[-1]), node_keys(after[720:]))
    np.testing.assert_array_equal(rev_keys(revs[-2]), node_keys(after[360:720]))


def test_rplidar_bulk_megabytes_random_and_mutated():
    rng = np.random.default_rng(2024)
    noise = rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    t0 = time.perf_counter()
    sizes = [int(x) for x in rng.integers(1, 4096, 50)]
    dec, revs = decode(noise, sizes)
    t_noise = time.perf_counter() - t0
    check_decoder(dec, revs, len(noise))
    # pure noise rarely passes the flag + angle-continuity checks
    assert dec.valid_nodes < 0.001 * len(noise) / NODE_LEN
    noise_nodes = dec.valid_nodes
    nodes = clean_revolutions(rng, 600)  # 1.08 MB of scans ...
    clean = nodes.tobytes()
    # ... hit by one fault every ~500 bytes, then three clean revolutions
    data = _mutate(rng, clean, len(clean) // 500)
    tail = clean_revolutions(rng, 3)
    data += tail.tobytes()
    t0 = time.perf_counter()
    dec, revs = decode(data, sizes)
    t_mut = time.perf_counter() - t0
    check_decoder(dec, revs, len(data))
    got = np.concatenate([rev_keys(r) for r in revs])
    truth = {tuple(x) for x in node_keys(np.concatenate([nodes, tail])).tolist()}
    ok = np.array([tuple(x) in truth for x in got.tolist()])
    right = float(ok.mean())
    # the protocol has no checksum over the distance: a flipped distance bit is a valid node
    # with a wrong range, which no decoder can catch; beyond that, garbage decodes to at most
    # a fraction of a node per fault
    faults = len(clean) // 500
    assert (~ok).sum() <= faults
    assert right > 0.99
    assert dec.valid_nodes > 0.97 * (len(nodes) + len(tail))
    np.testing.assert_array_equal(rev_keys(revs[-1]), node_keys(tail[720:]))
    print(f"\nRPLIDAR: 1 MiB noise {t_noise:.2f} s ({noise_nodes} nodes out of noise); "
          f"{len(data)} mutated bytes "
          f"{t_mut:.2f} s, {faults} faults, {int((~ok).sum())} wrong nodes "
          f"({100 * right:.3f} % of decoded nodes right)")


# ============================================================================== thruster link
def frames_stream(rng: np.random.Generator, n: int) -> tuple[bytes, list[tuple[int, int, bytes]]]:
    fr = []
    parts = []
    for i in range(n):
        ftype = int(rng.choice([0x01, 0x02, 0x81, 0x82]))
        payload = rng.integers(0, 256, {0x01: 12, 0x02: 0, 0x81: 2, 0x82: 2}[ftype],
                               dtype=np.uint8).tobytes()
        fr.append((ftype, i & 0xFF, payload))
        parts.append(encode_frame(ftype, i & 0xFF, payload))
    return b"".join(parts), fr


def decode_frames(data: bytes, sizes: list[int] | None = None):
    dec = FrameDecoder()
    out = []
    for c in _chunks(data, sizes or []):
        out += dec.feed(c)
    TOTALS["thruster_bytes"] += len(data)
    return dec, [(f.ftype, f.seq, f.payload) for f in out]


def check_frames(data: bytes, frames, known: set | None = None) -> None:
    for ftype, seq, payload in frames:
        assert len(payload) <= MAX_PAYLOAD
        if known is not None and (ftype, seq, payload) in known:
            continue
        assert encode_frame(ftype, seq, payload) in data  # nothing invented


@fuzz(150)
@given(data=st.binary(max_size=4000), sizes=st.lists(st.integers(1, 300), max_size=6))
def test_thruster_frames_random_bytes(data, sizes):
    dec, frames = decode_frames(data, sizes)
    check_frames(data, frames)
    _, one = decode_frames(data)
    assert one == frames
    assert dec.skipped_bytes <= len(data)


@fuzz(150)
@given(garbage=st.binary(min_size=1, max_size=400), seed=st.integers(0, 2**32 - 1),
       sizes=st.lists(st.integers(1, 64), max_size=4))
def test_thruster_frames_resync_after_garbage(garbage, seed, sizes):
    rng = np.random.default_rng(seed)
    head, _ = frames_stream(rng, 3)
    tail, fr = frames_stream(rng, 8)
    data = head + garbage + tail
    _, frames = decode_frames(data, sizes)
    check_frames(data, frames)
    # a fake frame started in the garbage can swallow at most MAX_PAYLOAD + 6 bytes
    assert frames[-5:] == fr[-5:]


def test_thruster_bulk_megabytes_random_and_mutated():
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    sizes = [int(x) for x in rng.integers(1, 512, 40)]
    t0 = time.perf_counter()
    dec, frames = decode_frames(noise, sizes)
    t_noise = time.perf_counter() - t0
    check_frames(noise, frames)
    clean, fr = frames_stream(rng, 100000)
    data = _mutate(rng, clean, len(clean) // 300)
    t0 = time.perf_counter()
    dec2, frames2 = decode_frames(data, sizes)
    t_mut = time.perf_counter() - t0
    check_frames(data, frames2, set(fr))
    assert len(frames2) > 0.95 * len(fr)
    print(f"\nthruster link: 1 MiB noise {t_noise:.2f} s ({len(frames)} frames passed the "
          f"checksum by chance); {len(data)} mutated bytes {t_mut:.2f} s, {len(frames2)} of "
          f"{len(fr)} frames, {dec2.bad_frames} bad frames")


# ============================================================================== QTM frames
def _qtm_packet(bodies: list[tuple], frame: int = 1, extra: bytes = b"") -> bytes:
    import struct

    comp = struct.pack("<ihh", len(bodies), 0, 0)
    for b in bodies:
        comp += struct.pack("<3f9f", *b)
    comp = struct.pack("<II", 8 + len(comp), 5) + comp + extra
    return struct.pack("<qII", 1_000_000, frame, 1) + comp


finite_or_not = st.one_of(st.floats(-1e6, 1e6), st.just(math.nan), st.just(math.inf))


@fuzz(120)
@given(n_bodies=st.integers(0, 3), index=st.integers(0, 3),
       values=st.lists(finite_or_not, min_size=36, max_size=36),
       seed=st.integers(0, 2**32 - 1), k=st.integers(0, 4))
def test_qtm_frames_missing_bodies_and_garbage(n_bodies, index, values, seed, k):
    """A 6D frame with fewer bodies than expected, untracked (NaN) bodies, garbage values or
    mangled bytes: the SDK callback never raises, and a pose is either None or finite."""
    from qtm_rt.packet import QRTPacket

    from console.io.qualisys import QualisysClient

    cli = QualisysClient("127.0.0.1", 1, "usv")
    cli._index = index
    bodies = [tuple(values[12 * i:12 * i + 12]) for i in range(n_bodies)]
    raw = _mutate(np.random.default_rng(seed), _qtm_packet(bodies), k)
    TOTALS["qtm_frames"] = TOTALS.get("qtm_frames", 0) + 1
    try:
        pkt = QRTPacket(raw)
    except Exception:  # noqa: BLE001 - the SDK refuses the bytes: nothing reaches the client
        return
    cli._on_packet(pkt)
    h = cli.health()
    got = cli.drain()
    if index >= n_bodies or k:
        assert len(got) + h["bad_packets"] >= 1
    for smp in got:
        assert smp.pose is None or np.all(np.isfinite(smp.pose))
    if index >= n_bodies and k == 0:
        assert not got and h["bad_packets"] == 1 and "bodies" in (h["error"] or "")


@fuzz(100)
@given(xml=st.one_of(st.text(max_size=200), st.binary(max_size=200),
                     st.sampled_from(["<The_6D><Body><Name>usv</Name></Body></The_6D>",
                                      "<QTM_Parameters_Ver_1.25><The_6D><Body/></The_6D>",
                                      "<The_6D><Body><Name></Name>", "<a/>", "\0\0"])))
def test_qtm_6d_parameters_garbage(xml):
    from console.io.qualisys import QualisysError, parse_6d_bodies

    TOTALS["qtm_frames"] = TOTALS.get("qtm_frames", 0) + 1
    try:
        names = parse_6d_bodies(xml)
    except QualisysError as e:
        assert str(e)
        return
    assert all(isinstance(n, str) for n in names)


# ============================================================================== file loaders
def _text_mutations():
    tokens = st.sampled_from(["nan", "inf", "-", "1e999", "-1", "0", "\n", " ", "#", "[", "]",
                              "=", "\"", "'", ":", ",", "\x00", "é", "1e-320", "99999999999"])
    return st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 3), tokens), min_size=1,
                    max_size=8)


def _apply_text(text: str, muts) -> str:
    s = text
    for pos, op, tok in muts:
        i = pos % (len(s) + 1)
        if op == 0:
            s = s[:i] + tok + s[i:]
        elif op == 1:
            s = s[:i] + s[i + len(tok):]
        elif op == 2:
            s = s[:i] + tok + s[i + len(tok):]
        else:
            s = s[:i]
    return s


def _write(name: str, data: bytes | str) -> Path:
    d = Path(tempfile.mkdtemp(prefix="usv-fuzz-"))
    p = d / name
    if isinstance(data, str):
        p.write_bytes(data.encode("utf-8", "surrogatepass"))
    else:
        p.write_bytes(data)
    TOTALS["loader_inputs"] += 1
    return p


CARMEN = "\n".join([
    "# message formats defined: PARAM SYNC ODOM FLASER",
    "ODOM 0 0 0 0 0 0 0.000246 pippo 0.000246",
    "FLASER 4 1.0 2.0 3.0 4.0 0.0 0.0 0.0 0.0 0.0 0.0 1.5 host 1.5",
    "FLASER 4 1.5 2.5 3.5 81.83 0.5 -0.25 0.1 0.5 -0.25 0.1 2.0",
]) + "\n"


@fuzz(100)
@given(muts=_text_mutations())
def test_carmen_loader_mutated(muts):
    from console.logs.carmen import CarmenError, read_carmen

    p = _write("a.log", _apply_text(CARMEN, muts))
    try:
        log = read_carmen(p)
    except CarmenError as e:
        assert str(e)
        return
    for s in log.scans:
        assert np.all(np.isfinite(s.ranges)) and np.all(s.ranges >= 0)


@fuzz(60)
@given(data=st.binary(max_size=300))
def test_carmen_loader_binary_and_gzip_garbage(data):
    from console.logs.carmen import CarmenError, read_carmen

    for name, blob in (("b.log", data), ("c.log.gz", b"\x1f\x8b" + data)):
        try:
            read_carmen(_write(name, blob))
        except CarmenError:
            pass


@pytest.fixture(scope="module")
def mcap_bytes(tmp_path_factory) -> bytes:
    from dataclasses import replace

    from console.apps.runner import run_scenario
    from console.missions.scenario import load_scenario

    p = tmp_path_factory.mktemp("mcap") / "run.mcap"
    run_scenario(replace(load_scenario("open-water"), time_limit_s=1.0), seed=0, record=p)
    return p.read_bytes()


def _mcap_read(p: Path) -> None:
    """Open and decode every accessor; the only exception allowed out is ``LogError``."""
    from console.recording.reader import LogError, read_log

    try:
        log = read_log(p)
    except LogError as e:
        assert str(e)
        return
    for access in (log.summary, lambda: log.poses("/pose/fused"), log.scans, log.events,
                   log.config, log.maps, log.paths, lambda: log.table("/cmd/thrust")):
        try:
            access()
        except LogError as e:
            assert str(e)


@fuzz(60)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 20), cut=st.booleans())
def test_mcap_loader_mutated(mcap_bytes, seed, k, cut):
    rng = np.random.default_rng(seed)
    data = _mutate(rng, mcap_bytes, k)
    if cut:
        data = data[:int(rng.integers(0, len(data) + 1))]
    _mcap_read(_write("run.mcap", data))


@fuzz(60)
@given(muts=_text_mutations(), name=st.sampled_from(["known-static", "thesis-7.5.1-crossing",
                                                     "nav-slam-jump"]))
def test_scenario_loader_mutated(muts, name):
    from console.missions.scenario import ScenarioError, builtin_scenarios, load_scenario

    text = builtin_scenarios()[name].read_text(encoding="utf-8")
    p = _write("s.toml", _apply_text(text, muts))
    try:
        load_scenario(str(p))
    except ScenarioError as e:
        assert str(e)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=12)


@fuzz(100)
@given(data=st.dictionaries(st.sampled_from(["name", "time_limit_s", "map", "start", "goal",
                                             "obstacles", "sensors", "seed", "config"]),
                            json_values, max_size=6))
def test_scenario_from_random_tables(data):
    from console.missions.scenario import ScenarioError, scenario_from_dict

    TOTALS["loader_inputs"] += 1
    base = {"name": "f", "map": {"builtin": "mclab"}, "start": {"pose": [2.0, 3.0, 0.0]},
            "goal": {"position": [6.0, 3.0]}}
    try:
        scenario_from_dict({**base, **data})
    except ScenarioError as e:
        assert str(e)


@fuzz(100)
@given(section=st.sampled_from(["los", "dw", "planner", "safety", "navigation", "hardware",
                                "server", "slam", "tracking", "colregs", "vessel", "loop"]),
       values=st.dictionaries(st.text(max_size=24), json_values, max_size=4),
       real_key=st.booleans(), data=st.data())
def test_config_from_random_tables(section, values, real_key, data):
    import dataclasses

    from console.config import Config, ConfigError, config_from_dict

    TOTALS["loader_inputs"] += 1
    if real_key:
        fields = [f.name for f in dataclasses.fields(getattr(Config(), section))]
        values = {data.draw(st.sampled_from(fields)): data.draw(json_values)}
    try:
        config_from_dict({section: values})
    except ConfigError as e:
        assert str(e)


CONFIG_TOML = """
[los]
speed_mps = 0.25
lookahead_m = 0.6
[planner]
neighbours = 16
[dw]
preset = "experiments"
alpha = 0.2
[safety]
recovery = "operator"
healthy_s = 2.0
[hardware]
thrust_table = [[-2.5, 1100.0], [0.0, 1500.0], [2.5, 1900.0]]
"""


@fuzz(80)
@given(muts=_text_mutations())
def test_config_file_mutated(muts):
    from console.config import ConfigError, load_config

    p = _write("c.toml", _apply_text(CONFIG_TOML, muts))
    try:
        load_config(p)
    except ConfigError as e:
        assert str(e)


MAP_YAML = ("image: m.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n")


def _pgm(w: int = 6, h: int = 4) -> bytes:
    body = bytes((i * 37) % 256 for i in range(w * h))
    return f"P5\n# fuzz\n{w} {h}\n255\n".encode() + body


@fuzz(100)
@given(muts=_text_mutations(), seed=st.integers(0, 2**32 - 1), k=st.integers(0, 6),
       ascii_pgm=st.booleans())
def test_map_loader_mutated(muts, seed, k, ascii_pgm):
    from console.gnc.grid import MapError, OccupancyGrid

    rng = np.random.default_rng(seed)
    pgm = b"P2\n3 2\n255\n0 255 100\n7 8 9\n" if ascii_pgm else _pgm()
    d = Path(tempfile.mkdtemp(prefix="usv-fuzz-"))
    (d / "m.pgm").write_bytes(_mutate(rng, pgm, k))
    (d / "map.yaml").write_text(_apply_text(MAP_YAML, muts), encoding="utf-8",
                                errors="surrogatepass")
    TOTALS["loader_inputs"] += 1
    try:
        g = OccupancyGrid.load(d / "map.yaml")
    except MapError as e:
        assert str(e)
        return
    assert g.resolution > 0 and np.all(np.isfinite(g.origin))
    assert g.data.min() >= -1 and g.data.max() <= 100


# ============================================================================== REST API
CORE = ("scenario", "paused", "stopped", "speed", "goal", "waypoints", "dw", "backend")


@pytest.fixture(scope="module")
def live_api(tmp_path_factory):
    from console.api.app import create_app
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime("open-water", speed=1.0,
                        recordings=tmp_path_factory.mktemp("fuzz-recordings"))
    rt.start()
    ticks = {"n": 0, "late": 0, "wall0": 0.0}
    step = rt.loop.step

    def counted(*a, **kw):
        out = step(*a, **kw)
        ticks["n"] += 1
        ticks["late"] += int(rt.loop.late)
        return out

    rt.loop.step = counted
    try:
        with TestClient(create_app(rt), raise_server_exceptions=False) as c:
            rt.wait_for(lambda s: s.mode == "following", 15)
            ticks["n"] = ticks["late"] = 0
            ticks["wall0"] = time.monotonic()
            yield rt, c, ticks
    finally:
        rt.shutdown()


def core_state(c) -> dict:
    s = c.get("/api/state").json()
    out = {k: s[k] for k in CORE}
    out["obstacles"] = sorted(o["id"] for o in s["obstacles"])
    return out


BAD_NUMBERS = [math.nan, math.inf, -math.inf, 10**400, -10**400, 1e308, -1e308, 10**20,
               "1.5", "", True, False, [], {}, [1.0, 2.0], {"x": 1}, "NaN", "Infinity"]
BAD_PAIRS = [[1.0], [1.0, 2.0, 3.0], [math.nan, 1.0], [1.0, math.inf], ["a", "b"], 1.0,
             [[1.0, 2.0]], [None, None], [True, False], [1e309, 0.0], list(range(100000))]


def _valid_bodies() -> dict[str, dict]:
    return {
        "/api/goal": {"x": 10.0, "y": 3.0},
        "/api/mission": {"waypoints": [[8.0, 3.0], [12.0, 3.5]], "speed_mps": 0.2},
        "/api/obstacles": {"kind": "box", "center": [14.0, 1.0], "size": [0.5, 0.4],
                           "velocity": [0.0, 0.05], "virtual": True, "name": "f"},
        "/api/speed": {"factor": 1.0},
        "/api/pause": {"paused": False},
        "/api/scenario": {"name": "open-water"},
        "/api/seek": {"t": 0.0},
        "/api/config/dw": {"alpha": 0.15},
        "/api/recording": {"on": False},
    }


# values for a field that no endpoint accepts, whatever the field
ALWAYS_BAD = BAD_NUMBERS[:5] + ["", [], {}, list(range(2000)), {"a": [1] * 1000}]


@st.composite
def bad_request(draw):
    """A JSON command with one thing certainly wrong, and the raw body to send."""
    bodies = _valid_bodies()
    path = draw(st.sampled_from(sorted(bodies)))
    body = dict(bodies[path])
    kind = draw(st.sampled_from(["field", "unknown_key", "not_object", "missing", "raw"]))
    if kind == "field":
        key = draw(st.sampled_from(sorted(body)))
        if key in ("center", "size", "velocity") or (key == "waypoints"):
            bad = draw(st.sampled_from(BAD_PAIRS if key != "waypoints" else
                                       [[], [[math.nan, 1.0]], [[1.0, 2.0, 3.0]], "abc",
                                        [[1.0, 2.0]] * 101, [[1e309, 1.0]], [["a", 1]], 3.0]))
        elif key == "kind":
            bad = draw(st.sampled_from(["triangle", "", None, 1, "BOX"]))
        elif key == "name" and path == "/api/obstacles":
            bad = draw(st.sampled_from([None, 1, "x" * 65, [], {"a": 1}]))
        elif key == "name":  # scenario
            bad = draw(st.sampled_from(["../etc/passwd", "open-water.toml", "/tmp/x", "", "\x00",
                                        "x" * 200, "no-such-scenario", 1, None]))
        elif key in ("virtual", "paused"):
            bad = draw(st.sampled_from([1, 0, "true", None, [], "yes"]))
        elif key == "factor":
            bad = draw(st.sampled_from(ALWAYS_BAD + [-1.0, 0.01, 51.0, 1e9]))
        elif key == "t":
            bad = draw(st.sampled_from(ALWAYS_BAD + [-1.0, -1e-9]))
        elif key == "alpha":
            bad = draw(st.sampled_from(ALWAYS_BAD + ["x"]))
        else:
            bad = draw(st.sampled_from(ALWAYS_BAD))
        body[key] = bad
        raw = json.dumps(body, allow_nan=True)
    elif kind == "unknown_key":
        body[draw(st.sampled_from(["__proto__", "extra", "X", "x y", "\u00e9"]))] = 1
        raw = json.dumps(body)
    elif kind == "not_object":
        raw = json.dumps(draw(st.sampled_from([[], [1, 2], "text", 3.5, None, True,
                                               list(range(50000))])))
    elif kind == "missing":
        key = draw(st.sampled_from(sorted(body)))
        if path in ("/api/config/dw",) or key in ("speed_mps", "size", "velocity", "virtual",
                                                   "name") and path != "/api/scenario":
            body = {"__missing__": True}  # optional keys: make it wrong another way
        else:
            body.pop(key)
        raw = json.dumps(body)
    else:
        raw = draw(st.sampled_from(["", "{", "{\"x\": }", "nul", "\x00\x01", "{\"x\": 1e999999}",
                                    "[" * 5000, "{\"a\":" * 3000, "\ud800", "{'x': 1}"]))
    return path, raw


@pytest.mark.xdist_group("fuzz-api")  # one runtime, in module order
@fuzz(260)
@given(req=bad_request())
def test_api_bad_commands_refused_and_change_nothing(live_api, req):
    rt, c, _ = live_api
    path, raw = req
    method = "PATCH" if path == "/api/config/dw" else "POST"
    before = core_state(c)
    r = c.request(method, path, content=raw.encode("utf-8", "surrogatepass"),
                  headers={"content-type": "application/json"})
    TOTALS["requests"] += 2
    assert 400 <= r.status_code < 500, (path, raw[:200], r.status_code, r.text[:300])
    detail = r.json()["detail"]
    assert isinstance(detail, str) and detail and "\n" not in detail
    assert core_state(c) == before, (path, raw[:200])
    assert rt.running and rt.error is None


PATH_ALPHABET = (string.printable + "\x00\x01\x7f\u00e9\u00df\u2603\u202e\ufeff\U0001f6a2"
                 "%/\\.:;?#&=+")
"""Characters of the fuzzed paths and queries: an explicit alphabet, because hypothesis's
default ``st.text()`` builds its Unicode character tables in one call that holds the GIL for
0.17 s (idle) to 0.7 s (loaded) — inside the measured window of the live loop, whose watchdog
it tripped (the remaining loaded failure of issue 15, found by the watchdog's thread dump:
the main thread was in hypothesis' ``intervalsets.union``)."""


@pytest.mark.xdist_group("fuzz-api")  # one runtime, in module order
@fuzz(80)
@given(which=st.sampled_from(["obstacle_get", "obstacle_delete", "map", "state_query",
                              "recording_file"]),
       value=st.one_of(st.text(alphabet=PATH_ALPHABET, max_size=30), st.integers(-10**30, 10**30),
                       st.sampled_from(["nan", "inf", "-1", "1e400", "%00", "..%2F..", "0x10",
                                        "../../etc/passwd", "..%2F..%2Fpyproject.toml",
                                        "/etc/passwd", "20261216-093000-x.mcap"])))
def test_api_bad_paths_and_queries(live_api, which, value):
    from urllib.parse import quote

    rt, c, _ = live_api
    before = core_state(c)
    v = quote(str(value), safe="")
    if which == "obstacle_get":
        r = c.get(f"/api/obstacles/{v}")
    elif which == "obstacle_delete":
        r = c.delete(f"/api/obstacles/{v}")
    elif which == "map":
        r = c.get(f"/api/map?format={v}&scale={v}")
    elif which == "recording_file":  # only names in the recordings folder's listing
        r = c.get(f"/api/recordings/{v or 'x'}")
        assert r.status_code == 404, (value, r.status_code)
    else:
        r = c.get(f"/api/state?{v}={v}")
    TOTALS["requests"] += 2
    assert r.status_code < 500, (which, value, r.status_code, r.text[:300])
    if r.status_code >= 400:
        assert isinstance(r.json()["detail"], str)
    assert core_state(c) == before
    assert rt.running


@pytest.mark.xdist_group("fuzz-api")  # one runtime, in module order
@fuzz(30)
@given(yaml=st.binary(max_size=400), pgm=st.binary(max_size=400),
       ctype=st.sampled_from(["multipart/form-data; boundary=XyZ", "multipart/form-data",
                              "application/json", "text/plain"]),
       framing=st.booleans())
def test_api_bad_map_uploads(live_api, yaml, pgm, ctype, framing):
    rt, c, _ = live_api
    before = core_state(c)
    if framing:
        body = (b"--XyZ\r\nContent-Disposition: form-data; name=\"yaml\"; filename=\"map.yaml\""
                b"\r\n\r\n" + yaml + b"\r\n--XyZ\r\nContent-Disposition: form-data; name=\"pgm\"; "
                b"filename=\"m.pgm\"\r\n\r\n" + pgm + b"\r\n--XyZ--\r\n")
    else:
        body = yaml + pgm
    r = c.put("/api/map", content=body, headers={"content-type": ctype})
    TOTALS["requests"] += 2
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
    assert core_state(c) == before
    assert rt.running


@pytest.mark.xdist_group("fuzz-api")  # one runtime, in module order
def test_api_giant_bodies_get_413(live_api):
    rt, c, _ = live_api
    before = core_state(c)
    # 2.4 MB of JSON made by bytes repetition: json.dumps of 200 000 pairs holds the GIL for
    # 0.25 s (idle) to over 1 s (loaded), which stalled the loop and tripped its watchdog
    # from inside the test itself
    big = b'{"waypoints": [' + b"[1.0, 2.0], " * 199999 + b"[1.0, 2.0]]}"
    r = c.post("/api/mission", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "too large" in r.json()["detail"]
    r = c.put("/api/map", content=b"x" * (9 << 20), headers={"content-type": "multipart/form-data"})
    assert r.status_code == 413
    TOTALS["requests"] += 2
    assert core_state(c) == before


@pytest.mark.xdist_group("fuzz-api")  # one runtime, in module order
def test_api_loop_kept_its_rate_under_the_fuzz(live_api):
    """Runs after the fuzz tests above on the same runtime (module order)."""
    rt, c, ticks = live_api
    s0 = rt.snapshot()
    w0 = time.monotonic()
    n0, late0 = ticks["n"], ticks["late"]
    # a short burst of refused requests, measured
    k = 0
    while time.monotonic() - w0 < 3.0:
        c.post("/api/goal", content='{"x": NaN, "y": 1}', headers={"content-type": "application/json"})
        c.get("/api/state")
        k += 2
    TOTALS["requests"] += k
    s1 = rt.snapshot()
    wall = time.monotonic() - w0
    total = time.monotonic() - ticks["wall0"]
    rate = (ticks["n"] - n0) / wall
    ratio = (s1.t - s0.t) / wall
    hz = rt.config.loop.control_hz
    print(f"\nloop under {k / wall:.0f} requests/s: {rate:.1f} control ticks/s "
          f"(target {hz:g}), sim/wall {ratio:.3f}, late ticks {ticks['late'] - late0} of "
          f"{ticks['n'] - n0}; since the fuzz began: {ticks['n'] / total:.1f} ticks/s, "
          f"{ticks['late']} late of {ticks['n']}")
    assert rt.running and rt.error is None
    assert 0.9 * hz <= rate <= 1.1 * hz
    assert 0.9 <= ratio <= 1.1
    assert ticks["n"] / total >= 0.9 * hz  # over the whole API fuzz, too
    wd = rt._watchdog
    assert wd is not None and wd.trips == 0, (
        f"the loop watchdog tripped {wd.trips} time(s): heartbeat age {wd.last_trip_age_s} s; "
        f"at {[round(x - ticks['wall0'], 2) for x in wd.trip_times]} s from the fuzz's start"
        f"{wd.trip_note()}")


# ============================================================================== schemathesis
try:
    import schemathesis

    HAVE_SCHEMATHESIS = True
except ImportError:  # pragma: no cover - optional test dependency
    schemathesis = None
    HAVE_SCHEMATHESIS = False

_ST_RUNTIME: list = []

if HAVE_SCHEMATHESIS:
    @pytest.fixture(scope="module")
    def api_schema():
        from console.api.app import create_app
        from console.live.runtime import ConsoleRuntime

        rt = ConsoleRuntime("open-water", speed=1.0,
                            recordings=Path(tempfile.mkdtemp(prefix="st-recordings-")))
        rt.start()
        _ST_RUNTIME.append(rt)
        app = create_app(rt)
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
        # seek re-runs the simulator up to t as fast as it can (t is clamped to the scenario's
        # time limit, tested in test_api_seek_on_the_simulator_is_bounded): each example would
        # be a whole run, so it is not a fuzz target; the telemetry WebSocket is not in the spec
        yield schema.exclude(path="/api/seek")
        rt.shutdown()

    st_schema = schemathesis.pytest.from_fixture("api_schema")

    @pytest.mark.slow
    @st_schema.parametrize()
    @settings(max_examples=20, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    def test_schemathesis_no_server_errors(case):
        rt = _ST_RUNTIME[-1]
        r = case.call()
        TOTALS["schemathesis_requests"] += 1
        assert r.status_code < 500, (case.method, case.path, r.status_code, r.text[:300])
        ct = r.headers.get("content-type") or [""]
        ct = ct[0] if isinstance(ct, list) else ct
        if r.status_code >= 400 and ct.startswith("application/json"):
            assert isinstance(r.json().get("detail"), str)
        assert rt.error is None, rt.error
else:
    @pytest.mark.skip(reason="schemathesis is not installed (pip install schemathesis)")
    def test_schemathesis_no_server_errors():
        pass


@pytest.mark.xdist_group("fuzz-api")  # one runtime, in module order
def test_strict_json_of_the_state_under_fuzz(live_api):
    """The state never carries NaN/inf, whatever was sent before."""
    _, c, _ = live_api

    def bad(tok):
        raise AssertionError(f"non-finite {tok}")

    json.loads(c.get("/api/state").text, parse_constant=bad)
    assert io is not None
