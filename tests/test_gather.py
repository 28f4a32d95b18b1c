"""Gathering training photos: reserved and evaluation images never get in, helpers and duplicates are skipped."""
import struct
import zlib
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


def _deb(tmp_path, package, images, files=None):
    """A minimal Debian archive named ``package`` holding ``images`` (and ``files``: name -> bytes) under
    usr/share/<package>/."""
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
    for name, data in (files or {}).items():
        (share / name).write_bytes(data)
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


def _rcc(version: int, files: dict[str, tuple[bytes, bool]]) -> bytes:
    """A Qt resource bundle as rcc writes it: root -> one directory 'res' -> the files."""
    names, name_at = b"", {}
    for n in ["res", *files]:
        name_at[n] = len(names)
        utf = n.encode("utf-16-be")
        names += struct.pack(">HI", len(n), 0) + utf
    data, data_at = b"", {}
    for n, (payload, compress) in files.items():
        blob = struct.pack(">I", len(payload)) + zlib.compress(payload) if compress else payload
        data_at[n] = len(data)
        data += struct.pack(">I", len(blob)) + blob
    extra = b"" if version == 1 else b"\0" * 8
    tree = struct.pack(">IHII", 0, 2, 1, 1) + extra                # root: 1 child at index 1
    tree += struct.pack(">IHII", name_at["res"], 2, len(files), 2) + extra
    for n, (_, compress) in files.items():
        tree += struct.pack(">IHHHI", name_at[n], 1 if compress else 0, 0, 0, data_at[n]) + extra
    head = 20 if version < 3 else 24
    t, d = head, head + len(tree)
    nm = d + len(data)
    header = b"qres" + struct.pack(">IIII", version, t, d, nm) + (b"\0\0\0\0" if version >= 3 else b"")
    return header + tree + data + names


@pytest.mark.parametrize("version", [1, 2, 3])
def test_qt_resource_bundles_are_read(tmp_path, version):
    from descpp.data.gather import _unpack_rcc_images
    from descpp.data.qt_resources import rcc_files

    png = b"\x89PNG fake image bytes" * 10
    path = tmp_path / "a.rcc"
    path.write_bytes(_rcc(version, {"x.png": (png, True), "notes.txt": (b"hello", False)}))
    assert rcc_files(path) == {"/res/x.png": png, "/res/notes.txt": b"hello"}
    written = _unpack_rcc_images(path, tmp_path / "out")
    assert [p.relative_to(tmp_path / "out").as_posix() for p in written] == ["res/x.png"]
    assert written[0].read_bytes() == png
    (tmp_path / "bad.rcc").write_bytes(b"nope" * 10)
    with pytest.raises(ValueError, match="qres"):
        rcc_files(tmp_path / "bad.rcc")


def test_qt_bundles_inside_deb_archives_are_read_once(tmp_path):
    from descpp.data.gather import deb_files

    ok, png = cv2.imencode(".png", _photo(4))
    bundle = _rcc(2, {"bus.png": (png.tobytes(), True), "notes.txt": (b"hello", False)})
    deb = _deb(tmp_path, "descpp-test-bundle", {"street.png": _photo(1)}, files={"photos.rcc": bundle})
    staging = tmp_path / "staging"
    name, files = deb_files(deb, staging)
    rel = [p.relative_to(staging).as_posix() for p in files]
    assert name == "descpp-test-bundle"
    assert rel == ["deb/descpp-test-bundle/usr/share/descpp-test-bundle/street.png",
                   "deb-rcc/descpp-test-bundle/photos/res/bus.png"]
    assert files[1].read_bytes() == png.tobytes()
    # The bundle's images lie beside the unpacked tree, so a second listing does not find them twice.
    assert deb_files(deb, staging) == (name, files)
