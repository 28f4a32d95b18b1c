"""Named weights: the authors' released checkpoints (fetched on request, verified) and ours (shipped).

The authors' files live in their GitHub repository at a pinned commit. descpp never ships them (the
repository has no licence file); it downloads them for a user who asks, into a cache folder
(``$DESCPP_HOME``, else the platform's cache directory), and verifies each download against its
git blob id (SHA-1 of ``b"blob <size>\\0" + content``), which needs neither size nor hash up front.
``DESCPP_OFFLINE=1`` forbids any download.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

AUTHORS_REPO = "ouotingwei/DescPP"
AUTHORS_COMMIT = "a3439573d793d0729f30ad01128c9d61f054efde"
AUTHORS_BASE_URL = f"https://raw.githubusercontent.com/{AUTHORS_REPO}/{AUTHORS_COMMIT}/"
AUTHORS_LICENCE = (f"no licence file in {AUTHORS_REPO}: fetched for your own use, never redistributed "
                   "by descpp; ask the authors before redistributing")


class FetchError(RuntimeError):
    """A download that failed, did not verify, or is not allowed (offline)."""


@dataclass(frozen=True)
class Entry:
    name: str
    preset: str | None           # None: not a network checkpoint (the vocabulary)
    kind: str                    # "checkpoint", "vocabulary" or "shipped"
    repo_path: str | None = None  # path inside the authors' repository
    blob: str | None = None      # git blob id of the file at AUTHORS_COMMIT
    licence: str = AUTHORS_LICENCE

    def url(self, base_url: str | None = None) -> str:
        return (base_url or AUTHORS_BASE_URL).rstrip("/") + "/" + self.repo_path


REGISTRY: dict[str, Entry] = {e.name: e for e in (
    Entry("authors-orb", "orb", "checkpoint", "weights/DescPP_ORB.pt", "0b0ddf876c97b6acd5b3a4a8a0e29e9a3ed243e0"),
    Entry("authors-sift", "sift", "checkpoint", "weights/DescPP_SIFT.pt", "37420a8bbd6c4ff56f68abf1af84a2f501a17d84"),
    Entry("authors-superpoint", "superpoint", "checkpoint", "weights/DescPP_SuperPoint.pt",
          "98dc62368368f9864213237afd527dd5b3852006"),
    Entry("authors-alike", "alike", "checkpoint", "weights/DescPP_ALIKE.pt", "71f8a47bd50b5005fa19d9876d2ff564502f29c0"),
    Entry("authors-vocabulary", None, "vocabulary", "Vocabulary/DescppVOC.zip",
          "0a68d0b470a7d586ed2ee742790e185f46989a5d"),
    Entry("descpp-orb", "orb", "shipped", licence="Apache-2.0 (this package)"),
    Entry("descpp-sift", "sift", "shipped", licence="Apache-2.0 (this package)"),
)}


def get_entry(name: str) -> Entry:
    if name not in REGISTRY:
        raise ValueError(f"unknown weights name {name!r}; known: {', '.join(REGISTRY)}")
    return REGISTRY[name]


def cache_dir() -> Path:
    """``$DESCPP_HOME``, else the platform cache folder (XDG on Linux) + ``/descpp``."""
    if os.environ.get("DESCPP_HOME"):
        return Path(os.environ["DESCPP_HOME"])
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "descpp"
    if os.name == "nt":
        return Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local")) / "descpp" / "Cache"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "descpp"


def offline() -> bool:
    return os.environ.get("DESCPP_OFFLINE", "").strip().lower() in ("1", "true", "yes")


def git_blob_id(path: str | Path) -> str:
    """Git's object id of the file's content: SHA-1 of ``b"blob <size>\\0" + content``."""
    path = Path(path)
    digest = hashlib.sha1(b"blob %d\0" % path.stat().st_size)
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def default_weights_path(preset: str) -> Path | None:
    """The shipped weights of ``preset``, or None when none ship with this version."""
    from importlib import resources

    path = Path(str(resources.files("descpp") / "weights" / f"{preset}.safetensors"))
    return path if path.is_file() else None


def cached_path(entry: Entry) -> Path:
    """Where ``entry``'s file lives once fetched (shipped entries: inside the package)."""
    if entry.kind == "shipped":
        return default_weights_path(entry.preset) or Path("<not shipped in this version>")
    return cache_dir() / AUTHORS_COMMIT[:12] / entry.repo_path


def vocabulary_dir(entry: Entry) -> Path:
    return cached_path(entry).with_suffix("")


def is_cached(entry: Entry) -> bool:
    if entry.kind == "vocabulary":
        return cached_path(entry).is_file() and vocabulary_dir(entry).is_dir()
    return cached_path(entry).is_file()


def fetch(name: str, base_url: str | None = None, progress: bool = True, force: bool = False,
          timeout: float = 60.0) -> Path:
    """Download ``name`` into the cache and verify its blob id; returns the cached file.

    The download goes to a temporary file beside the target and is renamed into place only after
    it verifies, so a failed, truncated or corrupted download leaves nothing behind. Vocabulary
    archives are unpacked next to the zip.
    """
    entry = get_entry(name)
    if entry.kind == "shipped":
        return cached_path(entry)
    target = cached_path(entry)
    if target.is_file() and not force and is_cached(entry):
        return target
    url = entry.url(base_url)
    if offline():
        raise FetchError(f"{name} is not in the cache ({target}) and DESCPP_OFFLINE is set; "
                         f"run `descpp weights fetch {name}` with network access (downloads {url})")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + f".part-{os.getpid()}")
    try:
        _download(url, tmp, progress, timeout, name)
        got = git_blob_id(tmp)
        if got != entry.blob:
            raise FetchError(f"{name}: downloaded file from {url} has git blob id {got}, "
                             f"expected {entry.blob} (corrupted, truncated or changed upstream); "
                             "nothing was written to the cache")
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    if entry.kind == "vocabulary":
        _unpack(target, vocabulary_dir(entry))
    return target


def _download(url: str, dest: Path, progress: bool, timeout: float, name: str):
    import urllib.error
    import urllib.request

    from tqdm import tqdm

    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers={"User-Agent": "descpp"}),
                                    timeout=timeout) as resp, open(dest, "wb") as out:
            total = resp.headers.get("Content-Length")
            with tqdm(total=int(total) if total else None, unit="B", unit_scale=True, desc=name,
                      disable=not progress, leave=False) as bar:
                for chunk in iter(lambda: resp.read(1 << 16), b""):
                    out.write(chunk)
                    bar.update(len(chunk))
    except urllib.error.HTTPError as exc:
        raise FetchError(f"{name}: {url} answered HTTP {exc.code} ({exc.reason}); "
                         f"retry `descpp weights fetch {name}` or pass --base-url to a mirror") from exc
    except (urllib.error.URLError, OSError) as exc:
        raise FetchError(f"{name}: cannot download {url}: {exc}; check the network, or fetch it "
                         f"elsewhere with `descpp weights fetch {name}` and copy {cache_dir()}") from exc


def _unpack(archive: Path, out: Path):
    tmp = out.with_name(out.name + f".part-{os.getpid()}")
    try:
        with zipfile.ZipFile(archive) as z:
            for member in z.namelist():  # refuse paths that escape the folder
                if member.startswith("/") or ".." in Path(member).parts:
                    raise FetchError(f"{archive}: unsafe path {member!r} in the archive")
            z.extractall(tmp)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except zipfile.BadZipFile as exc:
        raise FetchError(f"{archive} is not a zip archive: {exc}") from exc
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def resolve(name: str, base_url: str | None = None, progress: bool = True) -> Path:
    """The local file of ``name``, fetching it on first use (unless ``DESCPP_OFFLINE=1``)."""
    entry = get_entry(name)
    return cached_path(entry) if is_cached(entry) else fetch(name, base_url, progress)


def vocabulary_file(base_url: str | None = None, progress: bool = True) -> Path:
    """The authors' DBoW2 text vocabulary for enhanced ORB (fetched and unpacked on first use)."""
    entry = get_entry("authors-vocabulary")
    resolve(entry.name, base_url, progress)
    texts = sorted(vocabulary_dir(entry).rglob("*.txt"))
    if not texts:
        raise FetchError(f"{vocabulary_dir(entry)} holds no .txt vocabulary")
    return texts[0]


def verify(names=None) -> dict[str, str]:
    """``{name: "ok" | "missing" | "mismatch: <id>"}`` for the cached files."""
    status = {}
    for name in names or REGISTRY:
        entry = get_entry(name)
        path = cached_path(entry)
        if entry.kind == "shipped":
            status[name] = "ok" if path.is_file() else "missing"
        elif not path.is_file():
            status[name] = "missing"
        else:
            got = git_blob_id(path)
            status[name] = "ok" if got == entry.blob else f"mismatch: {got}"
    return status


def listing() -> list[dict]:
    return [{"name": e.name, "preset": e.preset, "kind": e.kind, "cached": is_cached(e),
             "path": str(cached_path(e)), "url": e.url() if e.repo_path else None, "blob": e.blob,
             "licence": e.licence} for e in REGISTRY.values()]
