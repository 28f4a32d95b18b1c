"""Gathering training photos: reserved and evaluation images never get in, helpers and duplicates are skipped."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from descpp.data.gather import gather, package_files, split_holdout
from descpp.data.images import read_image, skimage_data_dir


def _photo(seed, size=(320, 400)):
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 256, (size[0] // 8, size[1] // 8, 3), dtype=np.uint8), size[::-1],
                     interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def test_gather_keeps_photos_and_skips_everything_else(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for k in range(3):
        cv2.imwrite(str(src / f"photo{k}.png"), _photo(k))
    cv2.imwrite(str(src / "photo0_copy.jpg"), _photo(0))  # the same content recompressed
    astronaut = cv2.cvtColor(read_image(skimage_data_dir() / "astronaut.png"), cv2.COLOR_RGB2BGR)
    cv2.imwrite(str(src / "nice_portrait.jpg"), cv2.resize(astronaut, (300, 300)))  # an evaluation photo
    cv2.imwrite(str(src / "graf1.png"), _photo(7))                                   # reserved by name
    normal = np.zeros((300, 300, 3), np.uint8)
    normal[..., 0], normal[..., 1], normal[..., 2] = 255, 128, 128                   # BGR: a normal map
    normal[::7] = (230, 120, 140)
    cv2.imwrite(str(src / "wall.png"), normal)
    cv2.imwrite(str(src / "wall_spec.png"), _photo(8))                               # helper by name
    cv2.imwrite(str(src / "tiny.png"), _photo(9, (100, 120)))
    report = gather(sorted(src.iterdir()), tmp_path / "out", progress=False)
    assert len(report.kept) == 3
    assert report.skipped == {"duplicate": 1, "evaluation photo": 1, "reserved": 1, "helper map (content)": 1,
                              "helper map (name)": 1, "too small": 1}
    again = gather(sorted(src.iterdir()), tmp_path / "out", progress=False)  # idempotent names
    assert sorted(again.kept) == sorted(report.kept)
    held = split_holdout(tmp_path / "out", tmp_path / "val", 1)
    assert len(held) == 1 and len(list((tmp_path / "out").iterdir())) == 2
    with pytest.raises(ValueError, match="cannot hold out"):
        split_holdout(tmp_path / "out", tmp_path / "val", 5)


def test_reserved_packages_are_refused():
    with pytest.raises(ValueError, match="reserved for independent evaluation"):
        package_files("gnome-backgrounds")
    with pytest.raises((ValueError, RuntimeError), match="not installed|dpkg"):
        package_files("descpp-no-such-package")


def test_sources_record_where_each_image_came_from(tmp_path):
    from descpp.data.gather import pool_makeup, write_sources

    src = tmp_path / "src"
    src.mkdir()
    for k in range(3):
        cv2.imwrite(str(src / f"photo{k}.png"), _photo(k))
    report = gather(sorted(src.iterdir()), tmp_path / "out", progress=False)
    assert sorted(report.sources.values()) == sorted(str(p) for p in src.iterdir())
    names = sorted(report.sources)
    write_sources(tmp_path / "out", {n: {"package": "pkg-a" if i else "pkg-b", "path": report.sources[n]}
                                     for i, n in enumerate(names)})
    assert pool_makeup(tmp_path / "out") == {"pkg-a": 2, "pkg-b": 1}
    (tmp_path / "out" / names[0]).unlink()  # a file moved away (held out) drops from the record
    write_sources(tmp_path / "out", {})
    assert pool_makeup(tmp_path / "out") == {"pkg-a": 2}
    cv2.imwrite(str(tmp_path / "out" / "extra.png"), _photo(5))
    assert pool_makeup(tmp_path / "out") == {"pkg-a": 2, "unknown": 1}


def _deb(tmp_path, package, images):
    """A minimal Debian archive named ``package`` holding ``images`` under usr/share/<package>/."""
    import shutil
    import subprocess

    if shutil.which("dpkg-deb") is None:
        pytest.skip("dpkg-deb not available")
    root = tmp_path / f"{package}-root"
    (root / "DEBIAN").mkdir(parents=True)
    (root / "DEBIAN" / "control").write_text(
        f"Package: {package}\nVersion: 1.0\nArchitecture: all\nMaintainer: t <t@example.org>\nDescription: test\n")
    share = root / "usr" / "share" / package
    share.mkdir(parents=True)
    for name, img in images.items():
        cv2.imwrite(str(share / name), img)
    deb = tmp_path / f"{package}_1.0_all.deb"
    subprocess.run(["dpkg-deb", "--build", "--root-owner-group", str(root), str(deb)], check=True,
                   capture_output=True)
    return deb


def test_gather_reads_downloaded_deb_archives_without_installing(tmp_path):
    import json

    from descpp.cli import main

    deb = _deb(tmp_path, "descpp-test-photos", {"street.png": _photo(1), "room.jpg": _photo(2),
                                                "tiny.png": _photo(3, (100, 100))})
    out = tmp_path / "pool"
    assert main(["data", "gather", "--package", str(deb), "--out", str(out), "--json"]) == 0
    sources = json.loads((out / "sources.json").read_text())
    assert len(sources) == 2 and {v["package"] for v in sources.values()} == {"descpp-test-photos"}
    assert sorted(Path(v["path"]).name for v in sources.values()) == ["room.jpg", "street.png"]
    # A second run reuses the unpacked archive and keeps the same files.
    assert main(["data", "gather", "--package", str(deb), "--out", str(out), "--json"]) == 0
    assert json.loads((out / "sources.json").read_text()) == sources


def test_reserved_packages_are_refused_as_deb_archives_too(tmp_path):
    from descpp.data.gather import deb_files

    deb = _deb(tmp_path, "gnome-backgrounds", {"a.png": _photo(1)})
    with pytest.raises(ValueError, match="reserved for independent evaluation"):
        deb_files(deb, tmp_path / "staging")
    assert not (tmp_path / "staging").exists()
    (tmp_path / "not.deb").write_text("hello")
    with pytest.raises(ValueError, match="not a Debian archive"):
        deb_files(tmp_path / "not.deb", tmp_path / "staging")
    with pytest.raises(ValueError, match="does not exist"):
        deb_files(tmp_path / "missing.deb", tmp_path / "staging")


def test_images_opencv_refuses_to_decode_are_skipped_not_fatal(tmp_path):
    """OpenCV raises (rather than returning None) on images over OPENCV_IO_MAX_IMAGE_PIXELS."""
    import os
    import subprocess
    import sys

    src = tmp_path / "src"
    src.mkdir()
    cv2.imwrite(str(src / "huge.png"), _photo(1, (1600, 1600)))  # over the limit below
    cv2.imwrite(str(src / "photo.png"), _photo(2))
    code = ("import sys; from pathlib import Path; from descpp.data.gather import gather; "
            "r = gather(sorted(Path(sys.argv[1]).iterdir()), sys.argv[2], progress=False); print(r.skipped)")
    env = dict(os.environ, OPENCV_IO_MAX_IMAGE_PIXELS=str(1450 * 1450))  # scikit-image's photos still load
    out = subprocess.run([sys.executable, "-c", code, str(src), str(tmp_path / "out")], env=env,
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "{'unreadable': 1}"
