"""The Python package against the hmdkit command line: the same recording gives the same
events, the same LNES windows give the same poses, the same camera the same pixels.

Needs the built `hmdkit` binary (target/debug/hmdkit, or HMDKIT_BIN) for the comparisons, and
../shared/data for the real DVXplorer recording: without them those tests are SKIPPED, loudly
(run pytest with -rs to list why).
"""

import json
import os
import pathlib
import subprocess
import warnings

import numpy as np
import pytest

import hmdkit

REPO = pathlib.Path(__file__).resolve().parents[2]
SHARED_REC = REPO.parent / "shared" / "data" / "events" / "dvxplorer_sample.aedat4"
MODEL = REPO / "fixtures" / "model" / "eventego3d_random.onnx"
CAMERA = REPO / "fixtures" / "cameras" / "eventego3d-intrinsics.json"
SEED_REC = REPO / "fixtures" / "fuzz" / "aedat4" / "dv_lz4.aedat4"


def hmdkit_bin() -> pathlib.Path:
    b = pathlib.Path(os.environ.get("HMDKIT_BIN", REPO / "target" / "debug" / "hmdkit"))
    if not b.is_file():
        msg = f"SKIPPED: no hmdkit binary at {b} (cargo build, or set HMDKIT_BIN)"
        warnings.warn(msg)
        pytest.skip(msg)
    return b


def cli(*args: str) -> str:
    out = subprocess.run([str(hmdkit_bin()), *args], check=True, capture_output=True, text=True)
    return out.stdout


def shared_recording() -> pathlib.Path:
    if not SHARED_REC.is_file():
        msg = f"SKIPPED: {SHARED_REC} is missing (the real DVXplorer recording of ../shared/data)"
        warnings.warn(msg)
        pytest.skip(msg)
    return SHARED_REC


def test_real_recording_reads_to_the_reference_counts():
    events = hmdkit.read_events(shared_recording())
    assert events.dtype == hmdkit.EVENT_DTYPE
    assert len(events) == 111_954
    assert int(events["p"].sum()) == 55_023
    assert hmdkit.sensor_size(SHARED_REC) == (320, 240)
    info = json.loads(cli("events", "info", str(SHARED_REC), "--json"))
    assert info["events"] == len(events) and info["on"] == int(events["p"].sum())
    first, last = events[0], events[-1]
    assert [int(first["t_us"]), int(first["x"]), int(first["y"]), bool(first["p"])] == info["first"]
    assert [int(last["t_us"]), int(last["x"]), int(last["y"]), bool(last["p"])] == info["last"]


def test_chunks_concatenate_to_the_whole_recording():
    whole = hmdkit.read_events(SEED_REC)
    assert len(whole) > 0
    chunks = list(hmdkit.iter_events(SEED_REC, chunk=100))
    assert all(len(c) == 100 for c in chunks[:-1]) and 0 < len(chunks[-1]) <= 100
    assert np.array_equal(np.concatenate(chunks), whole)


def synthetic_recording(tmp_path) -> pathlib.Path:
    """A simulated calibration session of the headset camera (640x480, two slides), written
    by `hmdkit synth board --from-events --raw`."""
    rec = tmp_path / "session.aedat4"
    cli(
        "synth", "board", "--camera", str(CAMERA), "--target",
        str(REPO / "calib_targets" / "fisheye2-6x8-117mm.yaml"), "--from-events",
        "--raw", str(rec), "--count", "2", "--seed", "5", "--out", str(tmp_path / "synth"),
        "--quiet",
    )
    return rec


@pytest.mark.parametrize("which", ["synthetic", "real"])
def test_runner_reproduces_the_poses_of_hmdkit_run(tmp_path, which):
    rec = synthetic_recording(tmp_path) if which == "synthetic" else shared_recording()
    poses = tmp_path / "poses.jsonl"
    cli("run", "--model", str(MODEL), "--events", str(rec), "--out", str(poses), "--quiet")
    lines = [json.loads(l) for l in poses.read_text().splitlines()]
    assert len(lines) >= 10
    runner = hmdkit.Runner(MODEL, threads=2)
    windows = list(hmdkit.LnesWindows(rec))
    assert len(windows) == len(lines)
    worst = 0.0
    for (t_end, first, last, lnes), line in zip(windows, lines):
        assert lnes.shape == (2, 192, 256) and lnes.dtype == np.float32
        assert t_end == line["t_us"]
        j3d = runner.step(lnes, first, last)
        assert j3d.shape == (16, 3)
        worst = max(worst, float(np.abs(j3d - np.array(line["j3d"])).max()))
    print(f"Runner vs hmdkit run over {len(lines)} windows of the {which} recording: {worst:.2e} m at most")
    assert worst <= 1e-6
    t, frames = hmdkit.lnes_frames(rec)
    assert frames.shape == (len(lines), 2, 192, 256)
    assert np.array_equal(frames[0], windows[0][3]) and t[-1] == windows[-1][0]


def test_camera_projects_as_the_command_line(tmp_path):
    cam = hmdkit.Camera.load(CAMERA)
    assert cam.model == "scaramuzza" and cam.image_size == (640, 480)
    pts = np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 1.0], [1.0, 0.5, 0.1], [0.0, 0.0, -1.0]])
    px = cam.project(pts)
    assert np.isnan(px[3]).all()  # straight behind: not imaged
    args = [",".join(repr(float(v)) for v in p) for p in pts[:3]]
    out = cli("camera", "project", "--camera", str(CAMERA), *args).splitlines()
    assert len(out) == 3, out
    for line, q in zip(out, px[:3]):
        # "X,Y,Z -> u,v  (a deg off-axis)", pixels to 6 decimals.
        u, v = [float(x) for x in line.split("->")[1].split()[0].split(",")]
        assert abs(u - q[0]) < 2e-6 and abs(v - q[1]) < 2e-6, (line, q)
    rays = cam.unproject(px[:3])
    unit = pts[:3] / np.linalg.norm(pts[:3], axis=1, keepdims=True)
    assert np.abs(rays - unit).max() < 1e-9
    cam.save(tmp_path / "cam.yaml")
    again = hmdkit.Camera.load(tmp_path / "cam.yaml")
    assert np.abs(again.project(pts[:3]) - px[:3]).max() < 1e-9


def test_world_to_camera_and_metrics():
    cam = hmdkit.Camera.load(CAMERA)
    angle = 0.3
    m = np.eye(4)
    m[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    m[:3, 3] = [0.1, -0.2, 0.5]
    world = np.array([[0.0, 0.0, 1.0], [0.2, 0.1, 1.5], [np.nan, 0.0, 0.0]])
    p_cam, px = hmdkit.world_to_camera(cam, m, world)
    expect = world[:2] @ m[:3, :3].T + m[:3, 3]
    assert np.abs(p_cam[:2] - expect).max() < 1e-12
    assert np.isnan(p_cam[2]).all() and np.isnan(px[2]).all()
    assert np.abs(px[:2] - cam.project(expect)).max() < 1e-9

    rng = np.random.default_rng(3)
    truth = rng.normal(size=(5, 16, 3))
    pred = truth + rng.normal(scale=0.01, size=truth.shape)
    assert abs(hmdkit.mpjpe_mm(pred, truth) - 1e3 * np.linalg.norm(pred - truth, axis=2).mean()) < 1e-9
    # A similarity transform of the truth is a perfect prediction after alignment.
    r, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    r *= np.sign(np.linalg.det(r))
    moved = 1.7 * truth @ r.T + np.array([0.3, -1.0, 2.0])
    assert hmdkit.pa_mpjpe_mm(moved, truth) < 1e-6
    assert hmdkit.mpjpe_mm(moved, truth) > 100.0


def test_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.aedat4: cannot read"):
        hmdkit.read_events(tmp_path / "missing.aedat4")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError, match="unknown event file type"):
        hmdkit.read_events(tmp_path / "notes.txt")
    with pytest.raises(ValueError, match="not an ONNX model"):
        (tmp_path / "m.onnx").write_bytes(b"\x3f\x3f not a model")
        hmdkit.Runner(tmp_path / "m.onnx")
    runner = hmdkit.Runner(MODEL, threads=1)
    with pytest.raises(ValueError, match="expected"):
        runner.step(np.zeros((2, 10, 10), dtype=np.float32))


def test_mcap_files_decode_with_the_mcap_projects_own_protobuf_reader(tmp_path):
    """`hmdkit run --mcap` writes typed Foxglove messages: the Python `mcap` reader with
    `mcap-protobuf-support` (independent of the foxglove SDK that wrote them) decodes each
    message from the schema in the file."""
    try:
        from mcap.reader import make_reader
        from mcap_protobuf.decoder import DecoderFactory
    except ImportError:
        msg = "SKIPPED: mcap / mcap-protobuf-support not installed (tools/python-tests.sh installs them)"
        warnings.warn(msg)
        pytest.skip(msg)
    rec = synthetic_recording(tmp_path)
    poses, mcap_path = tmp_path / "poses.jsonl", tmp_path / "poses.mcap"
    cli("run", "--model", str(MODEL), "--events", str(rec), "--out", str(poses),
        "--mcap", str(mcap_path), "--quiet")
    lines = [json.loads(l) for l in poses.read_text().splitlines()]
    seen = {}
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            seen.setdefault(channel.topic, []).append(decoded)
    assert {t: len(m) for t, m in seen.items()} == {
        "/pose/skeleton": len(lines), "/pose/lnes": len(lines), "/tf": len(lines)}
    first = seen["/pose/skeleton"][0].entities[0]
    assert first.frame_id == "event_camera" and len(first.spheres) == 16
    head = first.spheres[0].pose.position
    assert np.allclose([head.x, head.y, head.z], lines[0]["j3d"][0], atol=1e-6)
    image = seen["/pose/lnes"][0]
    assert (image.width, image.height, image.encoding, len(image.data)) == (256, 192, "rgb8", 256 * 192 * 3)
