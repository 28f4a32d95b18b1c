"""Named weights: fetching the authors' checkpoints from a local server laid out like their repository."""
import dataclasses
import functools
import http.server
import io
import json
import threading
import zipfile

import numpy as np
import pytest
import torch

from descpp import hub, load_model
from descpp.cli import main



@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DESCPP_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("DESCPP_OFFLINE", raising=False)
    return tmp_path / "cache"


@pytest.fixture
def server(tmp_path):
    """A static HTTP server on 127.0.0.1 over ``tmp_path/repo``; yields (root folder, base URL)."""
    root = tmp_path / "repo"
    root.mkdir()
    handler = functools.partial(_QuietHandler, directory=str(root))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield root, f"http://127.0.0.1:{httpd.server_address[1]}/"
    httpd.shutdown()
    httpd.server_close()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def _serve(root, entry, data: bytes):
    path = root / entry.repo_path
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def _cache_files(cache):
    return sorted(p.name for p in cache.rglob("*") if p.is_file()) if cache.exists() else []


def test_blob_id_is_gits(tmp_path):
    (tmp_path / "f").write_bytes(b"hello\n")
    assert hub.git_blob_id(tmp_path / "f") == "ce013625030ba8dba906f756967f9e9ca394464a"  # git hash-object


def test_authors_sift_fetch_verify_load_and_parity(cache, server, anchors):
    ckpt, ref = anchors
    root, base = server
    _serve(root, hub.REGISTRY["authors-sift"], ckpt.read_bytes())
    path = hub.fetch("authors-sift", base_url=base, progress=False)
    assert path.is_file() and hub.git_blob_id(path) == hub.REGISTRY["authors-sift"].blob
    assert hub.verify(["authors-sift"]) == {"authors-sift": "ok"}
    model = load_model("sift", weights="authors")
    for i in range(int(ref["n_inputs"])):
        with torch.no_grad():
            out = model(torch.from_numpy(ref[f"desc_in_{i}"]), torch.from_numpy(ref[f"kpts_norm_{i}"]))
        assert np.abs(out.numpy() - ref[f"out_{i}"]).max() <= 1e-5


@pytest.mark.parametrize("damage", ["corrupt", "truncate", "missing"])
def test_bad_downloads_leave_nothing(cache, server, tmp_path, monkeypatch, damage):
    root, base = server
    torch.save(load_model("orb").state_dict(), tmp_path / "good.pt")
    good = (tmp_path / "good.pt").read_bytes()
    entry = dataclasses.replace(hub.REGISTRY["authors-orb"], blob=hub.git_blob_id(tmp_path / "good.pt"))
    monkeypatch.setitem(hub.REGISTRY, "authors-orb", entry)
    if damage == "corrupt":
        bad = bytearray(good)
        bad[len(bad) // 2] ^= 0xFF
        _serve(root, entry, bytes(bad))
        match = f"expected {entry.blob}"
    elif damage == "truncate":
        _serve(root, entry, good[:-100])
        match = f"expected {entry.blob}"
    else:
        match = "HTTP 404"
    with pytest.raises(hub.FetchError, match=match):
        hub.fetch("authors-orb", base_url=base, progress=False)
    assert _cache_files(cache) == []


@pytest.mark.parametrize("preset", ["orb", "superpoint", "alike"])
def test_other_presets_fetch_and_load_strictly(cache, server, tmp_path, monkeypatch, preset):
    """Their real files are not reachable here: serve a state dict of ours in the authors' format."""
    root, base = server
    torch.manual_seed(1)
    model = load_model(preset)
    for p in model.parameters():
        p.data.normal_()
    torch.save(model.state_dict(), tmp_path / "ckpt.pt")
    name = f"authors-{preset}"
    entry = dataclasses.replace(hub.REGISTRY[name], blob=hub.git_blob_id(tmp_path / "ckpt.pt"))
    monkeypatch.setitem(hub.REGISTRY, name, entry)
    _serve(root, entry, (tmp_path / "ckpt.pt").read_bytes())
    assert main(["weights", "fetch", name, "--base-url", base, "--json"]) == 0
    back = load_model(preset, weights="authors")
    for k, v in model.state_dict().items():
        assert torch.equal(back.state_dict()[k], v), k


def test_offline_error_names_the_command_and_url(cache, monkeypatch):
    monkeypatch.setenv("DESCPP_OFFLINE", "1")
    with pytest.raises(hub.FetchError, match=r"descpp weights fetch authors-orb.*DescPP_ORB\.pt"):
        load_model("orb", weights="authors")
    with pytest.raises(hub.FetchError, match="DESCPP_OFFLINE"):
        from descpp import Enhancer

        Enhancer("sift", weights="authors")


def test_unreachable_server_error(cache):
    with pytest.raises(hub.FetchError, match="cannot download http://127.0.0.1:9/"):
        hub.fetch("authors-sift", base_url="http://127.0.0.1:9/", progress=False, timeout=5)
    assert _cache_files(cache) == []


def test_preset_and_checkpoint_mismatch_names_both(cache):
    from descpp import CheckpointError

    with pytest.raises(CheckpointError, match="'authors-sift' are for preset 'sift', not 'orb'"):
        load_model("orb", weights="authors-sift")


def test_vocabulary_is_fetched_unpacked_and_readable(cache, server, monkeypatch, tmp_path):
    from descpp.slam.vocabulary import build_vocabulary, load_text, save_text

    root, base = server
    rng = np.random.default_rng(0)
    voc = build_vocabulary([rng.integers(0, 256, (200, 32), dtype=np.uint8) for _ in range(3)], k=3, L=2)
    save_text(voc, tmp_path / "DescppVOC.txt")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.write(tmp_path / "DescppVOC.txt", "DescppVOC.txt")
    (tmp_path / "voc.zip").write_bytes(buf.getvalue())
    entry = dataclasses.replace(hub.REGISTRY["authors-vocabulary"], blob=hub.git_blob_id(tmp_path / "voc.zip"))
    monkeypatch.setitem(hub.REGISTRY, "authors-vocabulary", entry)
    _serve(root, entry, buf.getvalue())
    path = hub.vocabulary_file(base_url=base, progress=False)
    back = load_text(path)
    assert back.n_words == voc.n_words


def test_weights_list_json(cache, capsys):
    assert main(["weights", "list", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) >= {"authors-orb", "authors-sift", "authors-superpoint", "authors-alike",
                         "authors-vocabulary", "descpp-orb", "descpp-sift"}
    assert rows["authors-orb"]["cached"] is False
    assert rows["authors-orb"]["url"].endswith(f"{hub.AUTHORS_COMMIT}/weights/DescPP_ORB.pt")
    assert rows["authors-orb"]["path"].startswith(str(cache))


def test_eval_method_accepts_registry_names(cache):
    from descpp.methods import parse_method

    m = parse_method("sift+descpp:authors")
    assert m.weights == "authors" and m.enhanced
    with pytest.raises(FileNotFoundError, match="weights file not found"):
        parse_method("orb+descpp:authors-nothing")
