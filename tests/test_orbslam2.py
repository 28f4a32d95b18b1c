"""The real ORB-SLAM2 through descpp: settings, frame logs, the evaluation around the binary, and (with
../shared/third_party and the tool chain) the build and short runs with raw and enhanced ORB."""
import os
import shutil
import stat
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from descpp.slam.orbslam2 import LOST, NOT_INITIALIZED, OK, ORBSLAM2Settings, read_frame_log, write_settings

from .conftest import SHARED

REPO = Path(__file__).resolve().parents[1]
BUILD_SCRIPT = REPO / "integrations" / "orbslam" / "orbslam2" / "build.sh"


@pytest.fixture(scope="module")
def room(photo_dir, tmp_path_factory):
    from descpp.slam.synth import synthesize_stereo

    out = tmp_path_factory.mktemp("room")
    return synthesize_stereo(photo_dir, out, scene="room", n_frames=40, size=(320, 240), focal=240.0, noise=0.5)


def test_settings_file_carries_the_calibration(room, tmp_path):
    import cv2

    from descpp.slam.datasets import load_kitti

    seq = load_kitti(room)
    path = write_settings(seq, tmp_path / "s.yaml", ORBSLAM2Settings(n_features=1234))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("Camera.fx").real() == pytest.approx(240.0)
    assert fs.getNode("Camera.bf").real() == pytest.approx(240.0 * 0.3)
    assert (fs.getNode("Camera.width").real(), fs.getNode("Camera.height").real()) == (320, 240)
    assert fs.getNode("Camera.fps").real() == pytest.approx(10.0)
    assert fs.getNode("ORBextractor.nFeatures").real() == 1234


def _log_line(i, state, points, T=None):
    pose = " ".join(["nan"] * 12) if T is None else " ".join(f"{v:.9f}" for v in T[:3].ravel())
    return f"{i} {0.1 * i:.6f} {state} {points} 10.0 5.0 40.0 {pose}\n"


def test_frame_log_and_map_segments(tmp_path):
    T = np.eye(4)
    states = [NOT_INITIALIZED, OK, OK, LOST, NOT_INITIALIZED, OK, OK]
    (tmp_path / "f.txt").write_text("# header\n" + "".join(
        _log_line(i, s, 100 + i, T if s == OK else None) for i, s in enumerate(states)))
    log = read_frame_log(tmp_path / "f.txt")
    assert log.tracked.tolist() == [s == OK for s in states]
    assert log.segments().tolist() == [0, 0, 0, 0, 1, 1, 1]  # a reset starts a second map
    assert np.isnan(log.T_wc[3, 0, 0]) and log.T_wc[1, 0, 0] == 1.0
    (tmp_path / "bad.txt").write_text("0 0 2 5\n")
    with pytest.raises(ValueError, match="19 columns"):
        read_frame_log(tmp_path / "bad.txt")


FAKE = """\
#!{python}
# Stands in for stereo_kitti: reads the sequence's ground truth and logs it as ORB-SLAM2 would,
# losing frames 10-11 and re-initialising at frame 12 (a second map with its own origin).
import os, sys
import numpy as np
vocabulary, settings, seq = sys.argv[1:4]
assert open(vocabulary).readline().split()[:2] == ["6", "2"], "wrong vocabulary"
gt = np.loadtxt(os.path.join(seq, "poses.txt")).reshape(-1, 3, 4)
T = np.tile(np.eye(4), (len(gt), 1, 1)); T[:, :3] = gt
enhance = 7.0 if os.environ.get("DESCPP_MODEL") else 0.0
assert os.environ["ORBSLAM2_HEADLESS"] == "1"
with open(os.environ["ORBSLAM2_FRAME_LOG"], "w") as f:
    f.write("# frame ...\\n")
    for i in range(len(T)):
        state = 3 if i in (10, 11) else (1 if i == 12 else 2)
        origin = T[0] if i < 12 else T[13] @ np.diag([1, 1, 1, 1.0])
        rel = np.linalg.inv(origin) @ T[i]
        pose = " ".join(["nan"] * 12) if state != 2 else " ".join(f"{{v:.9f}}" for v in rel[:3].ravel())
        f.write(f"{{i}} {{0.1 * i:.6f}} {{state}} {{200 + (50 if enhance else 0)}} 20.0 {{enhance}} 60.0 {{pose}}\\n")
"""


def test_evaluation_around_the_binary(room, tmp_path):
    from descpp.slam.evaluate import summary_table
    from descpp.slam.orbslam2 import evaluate_orbslam2

    fake = tmp_path / "stereo_kitti"
    fake.write_text(textwrap.dedent(FAKE.format(python=sys.executable)))
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    voc = tmp_path / "voc.txt"
    voc.write_text("6 2 0 0\n")
    res = evaluate_orbslam2([str(room)], ["orb", "orb+descpp"], {"orb": voc, "orb+descpp": voc}, fake,
                            tmp_path / "work", runs=2, progress=False)
    assert list(res["sequences"]) == [room.name]
    raw, enh = (res["sequences"][room.name]["methods"][m] for m in ("orb", "orb+descpp"))
    assert raw["tracked_fraction"] == pytest.approx(37 / 40)
    assert raw["segments_mean"] == 2 and raw["ate_mean"] < 1e-6  # each map aligned on its own: exact
    assert not raw["reliable"] and raw["failed_runs"] == 2        # 92.5 % tracked < 95 %
    assert enh["tmp_mean"] == 250 and raw["tmp_mean"] == 200
    assert enh["time_per_frame_ms"] == {"extract": 20.0, "enhance": 7.0, "track": 33.0}
    assert (tmp_path / "work" / "model_orb_descpp_fp32.pt").is_file()  # the shipped ORB weights, exported for the kit
    assert res["dtype"] == "fp32" and res["methods"]["orb+descpp"]["tmp_mean"] == 250
    assert "FAILED" in summary_table(res) and "extract / enhance / track" in summary_table(res)
    int8 = evaluate_orbslam2([str(room)], ["orb+descpp"], {"orb+descpp": voc}, fake, tmp_path / "w8", runs=1,
                             progress=False, dtype="int8")
    exported = torch.jit.load(str(tmp_path / "w8" / "model_orb_descpp_int8.pt"))
    assert int8["dtype"] == "int8" and any("quantized" in str(n.kind()) for n in exported.inlined_graph.nodes())
    with pytest.raises(ValueError, match="fp32 or int8"):
        evaluate_orbslam2([str(room)], ["orb+descpp"], {"orb+descpp": voc}, fake, tmp_path / "w9", dtype="bf16",
                          progress=False)
    with pytest.raises(ValueError, match="no vocabulary"):
        evaluate_orbslam2([str(room)], ["orb"], {}, fake, tmp_path / "w2", progress=False)
    with pytest.raises(ValueError, match="not 'orb'"):
        evaluate_orbslam2([str(room)], ["sift"], {"sift": voc}, fake, tmp_path / "w2", progress=False)


def test_command_names_what_is_missing(room, tmp_path):
    from descpp.cli import main

    args = ["slam", "orbslam2", "--sequence", str(room), "--method", "orb", "--vocabulary", f"orb={tmp_path / 'v'}"]
    assert main(args + ["--binary", str(tmp_path / "none")]) == 2
    (tmp_path / "bin").write_text("")
    assert main(args + ["--binary", str(tmp_path / "bin")]) == 2  # the vocabulary file is missing


def _toolchain_missing():
    third = SHARED / "third_party"
    if not (third / "ORB_SLAM2-f2e6f51.tar.gz").is_file():
        return "../shared/third_party is not present"
    for tool in ("cmake", "g++", "make", "patch"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    for header in ("/usr/include/eigen3/Eigen/Core", "/usr/include/GL/glew.h",
                   "/usr/lib/x86_64-linux-gnu/cmake/opencv4/OpenCVConfig.cmake"):
        if not Path(header).exists():
            return f"{header} is missing (apt-get install libeigen3-dev libglew-dev libopencv-dev)"
    return None


@pytest.fixture(scope="module")
def room_start(photo_dir, tmp_path_factory):
    """The first 50 frames of the default room (512 x 384, f = 380 px): the default's motion per frame."""
    from descpp.slam.synth import synthesize_stereo

    out = synthesize_stereo(photo_dir, tmp_path_factory.mktemp("room_start"), scene="room", n_frames=150)
    for side in ("image_0", "image_1"):
        for img in sorted((out / side).glob("*.png"))[50:]:
            img.unlink()
    for name in ("times.txt", "poses.txt"):
        lines = (out / name).read_text().splitlines()[:50]
        (out / name).write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.skipif(_toolchain_missing() is not None, reason=str(_toolchain_missing()))
def test_orbslam2_tracks_a_generated_sequence_with_raw_and_enhanced_orb(room_start, tmp_path):
    room = room_start
    import subprocess

    from descpp.slam.orbslam2 import evaluate_orbslam2
    from descpp.slam.vocabulary import build_vocabulary, save_text

    build = Path(os.environ.get("DESCPP_ORBSLAM2_BUILD", Path.home() / ".cache" / "descpp" / "orbslam2"))
    env = dict(os.environ, PYTHON=sys.executable, DESCPP_THIRD_PARTY=str(SHARED / "third_party"))
    proc = subprocess.run(["bash", str(BUILD_SCRIPT), str(build)], env=env, capture_output=True, text=True,
                          timeout=3600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    binary = Path(proc.stdout.strip().splitlines()[-1])
    assert binary.is_file()
    again = subprocess.run(["bash", str(BUILD_SCRIPT), str(build)], env=env, capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0 and "building" not in again.stderr  # the second call reuses everything
    from descpp import Enhancer
    from descpp.data.images import read_image
    from descpp.features import extract

    vocabularies = {}
    enhancer = Enhancer("orb")
    frames = [read_image(p) for p in sorted((room / "image_0").glob("*.png"))[::8]]
    for method in ("orb", "orb+descpp"):
        descs = []
        for img in frames:
            f = extract(img, "orb", n_features=1000)
            descs.append((enhancer.enhance(f) if method != "orb" else f)["descriptors"])
        voc = build_vocabulary(descs, k=6, L=3)
        save_text(voc, tmp_path / f"{method}.txt")
        vocabularies[method] = tmp_path / f"{method}.txt"
    res = evaluate_orbslam2([str(room)], ["orb", "orb+descpp"], vocabularies, binary, tmp_path / "work",
                            runs=1, progress=False)
    for method in ("orb", "orb+descpp"):
        r = res["sequences"][room.name]["methods"][method]
        assert r["tracked_fraction"] >= 0.95, (method, r)
        assert r["ate_mean"] < 0.3, (method, r)        # metres, over a few metres of motion: a sane trajectory
        assert r["tmp_mean"] > 50
    assert res["sequences"][room.name]["methods"]["orb+descpp"]["time_per_frame_ms"]["enhance"] > 1.0
    assert res["sequences"][room.name]["methods"]["orb"]["time_per_frame_ms"]["enhance"] < 1.0
