"""One transformation at a time: does an enhancer keep the invariances of the descriptor it enhances?

ORB and SIFT are invariant to in-plane rotation and (within their pyramids) to scale by
construction; an enhancer that reads keypoint geometry can lose that. Each photo of a folder is
paired with views made by a single change — zoom, in-plane rotation, out-of-plane tilt (a camera
orbiting the plane), a photometric change, or (on request) a crop: the same pixels with all but a
centred rectangle blacked out, so that only the *context* of the surviving keypoints changes, as
it does at the cut-off corners of a rotation or outside a zoom — and every method matches the photo against each view
(mutual nearest neighbours). A row's figure is the MMA@t over the photos, the D2-Net measure of
``eval.hpatches``; an enhanced method is compared with the raw extractor it enhances.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.augment import orbit_homography, photometric, warp_image
from ..data.images import limit_side, list_images, read_image
from ..inputs import jitter_geometry, jittered_zorder, reorder_rows
from ..zorder import inverse_permutation
from ..matching import match, output_change
from ..methods import Method, parse_method
from .hpatches import THRESHOLDS, FeatureCache, pair_accuracy

FAMILIES = ("zoom", "rotation", "tilt", "photometric", "crop")


@dataclass(frozen=True)
class Change:
    """A single transformation: ``zoom`` (factor), ``rotation`` / ``tilt`` (degrees), ``photometric``
    (strength in (0, 1], :func:`~descpp.data.augment.photometric`), ``crop`` (the fraction of the
    image's area kept, in (0, 1]: a centred rectangle of the image's aspect; not a default row)."""

    family: str
    value: float

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"unknown change {self.family!r}; choose from {FAMILIES}")
        if self.family == "tilt" and not 0 <= self.value < 90:
            raise ValueError(f"tilt must be in [0, 90) degrees, got {self.value}")
        if self.family in ("zoom", "photometric") and not self.value > 0:
            raise ValueError(f"{self.family} must be > 0, got {self.value}")
        if self.family == "crop" and not 0 < self.value <= 1:
            raise ValueError(f"crop keeps a fraction of the area in (0, 1], got {self.value}")

    @property
    def label(self) -> str:
        unit = {"zoom": "x", "rotation": " deg", "tilt": " deg", "photometric": "", "crop": " of the area"}[self.family]
        return f"{self.family} {self.value:g}{unit}"

    def apply(self, image: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(view, H)`` with ``H`` mapping ``image``'s pixels to the view's. ``rng`` draws the tilt
        axis and the photometric change."""
        h, w = image.shape[:2]
        if self.family == "photometric":
            return photometric(image, rng, self.value), np.eye(3)
        if self.family == "crop":
            side = np.sqrt(self.value)
            y0, x0 = int(round(h * (1 - side) / 2)), int(round(w * (1 - side) / 2))
            view = np.zeros_like(image)
            view[y0:h - y0, x0:w - x0] = image[y0:h - y0, x0:w - x0]
            return view, np.eye(3)
        H = orbit_homography(w, h, rotation_deg=self.value if self.family == "rotation" else 0.0,
                             zoom=self.value if self.family == "zoom" else 1.0,
                             tilt_deg=self.value if self.family == "tilt" else 0.0,
                             tilt_axis_deg=rng.uniform(0, 180))
        return warp_image(image, H), H


DEFAULT_CHANGES = tuple(Change(f, v) for f, vs in (
    ("zoom", (1.4, 1.6, 2.0)), ("rotation", (30, 60, 90, 180)), ("tilt", (20, 40, 60)),
    ("photometric", (0.5, 1.0))) for v in vs)


def parse_change(spec: str) -> Change:
    """``"rotation:90"`` -> ``Change("rotation", 90.0)``."""
    family, _, value = spec.partition(":")
    try:
        return Change(family.strip(), float(value))
    except ValueError as e:
        if "could not convert" in str(e):
            raise ValueError(f"change {spec!r}: expected FAMILY:VALUE, e.g. rotation:90 or zoom:2") from None
        raise


def evaluate_invariance(images, methods: list[Method], changes=DEFAULT_CHANGES, seed: int = 0,
                        max_side: int = 640, cache_dir: str | Path | None = None,
                        progress: bool = True) -> dict:
    """MMA of every method on every change; enhanced methods get their raw extractor added.

    ``images`` is a folder or a list of image files. Returns the JSON-ready results:
    ``rows`` (one per change), ``methods[name]["mma"]`` (rows x thresholds) and, for an enhanced
    method, ``methods[name]["delta3"]`` (its MMA@3 minus its raw extractor's, per row),
    ``"delta3_per_image"`` (photos x rows) and ``"delta3_se"`` (per row, the standard error of the
    mean over the photos; None for one photo). A row's change is a mean over photos whose own
    changes spread widely (a few symmetric or repetitive images can lose tenths where most move
    by hundredths), so a threshold on it means little without its standard error.
    """
    from tqdm import tqdm

    paths = list_images(images) if isinstance(images, (str, Path)) else [Path(p) for p in images]
    if not paths:
        raise ValueError("evaluate_invariance needs at least one image")
    methods = list(methods)
    for m in list(methods):
        if m.enhanced and not any(not o.enhanced and o.extractor_name == m.extractor_name for o in methods):
            methods.insert(0, Method(m.extractor_name, m.extractor_name, n_features=m.n_features))
    cache = FeatureCache(Path(cache_dir) / f"inv-s{seed}-m{max_side}" if cache_dir else None)
    built = {m.name: m.build() for m in methods}
    per = {m.name: np.zeros((len(paths), len(changes), len(THRESHOLDS))) for m in methods}  # each photo's MMA
    n_matches = {m.name: np.zeros(len(changes)) for m in methods}
    frame = {m.name: [] for m in methods if m.enhanced}
    order = {m.name: [] for m in methods if m.enhanced}
    for j, path in enumerate(tqdm(paths, desc="invariance", disable=not progress)):
        img = limit_side(read_image(path), max_side)
        rng = np.random.default_rng([seed, j])
        views = [c.apply(img, rng) for c in changes]
        tag = f"{j:04d}-{path.stem}"
        raw_of_image: dict = {}  # the raw features of this photo and its views, shared by the methods
        for m in methods:
            extractor, enhancer = built[m.name]
            raw_key = m.raw_cache_key()
            shared = raw_key or m.name  # precomputed features (no raw key) are not shared

            def features(name, image):
                if (shared, name) not in raw_of_image:
                    raw_of_image[shared, name] = cache.get(raw_key, tag, name, lambda: extractor(image))
                raw = raw_of_image[shared, name]
                return raw if enhancer is None else enhancer.enhance(raw)
            ref = features("ref", img)
            if hasattr(enhancer, "run"):  # a network (not just any object with .enhance)
                raw = raw_of_image[shared, "ref"]
                frame[m.name].append(frame_dependence(enhancer, raw, np.random.default_rng([seed, j, 1])))
                order[m.name].append(order_dependence(enhancer, raw, np.random.default_rng([seed, j, 2])))
            for r, (change, (view, H)) in enumerate(zip(changes, views)):
                other = features(change.label.replace(" ", "_"), view)
                _, idxs = match(ref["descriptors"], other["descriptors"])
                per[m.name][j, r] = pair_accuracy(ref["keypoints"], other["keypoints"], idxs, H)
                n_matches[m.name][r] += len(idxs)
    i3 = THRESHOLDS.index(3)
    results = {"images": [str(p) for p in paths], "seed": seed, "max_side": max_side,
               "thresholds": list(THRESHOLDS),
               "rows": [{"family": c.family, "value": c.value, "label": c.label} for c in changes],
               "methods": {}}
    for m in methods:
        mma = per[m.name].mean(axis=0)
        entry = {"mma": mma.tolist(), "n_matches": (n_matches[m.name] / len(paths)).tolist(),
                 "enhanced": m.enhanced}
        if m.enhanced:
            base = next(o for o in methods if not o.enhanced and o.extractor_name == m.extractor_name)
            entry["baseline"] = base.name
            per_photo = per[m.name][:, :, i3] - per[base.name][:, :, i3]
            entry["delta3"] = per_photo.mean(axis=0).tolist()
            entry["delta3_per_image"] = per_photo.tolist()
            entry["delta3_se"] = (per_photo.std(axis=0, ddof=1) / np.sqrt(len(paths))).tolist() \
                if len(paths) > 1 else None
            entry["frame_dependence"] = float(np.mean(frame[m.name])) if frame[m.name] else None
            entry["order_dependence"] = float(np.mean(order[m.name])) if order[m.name] else None
        results["methods"][m.name] = entry
    return results


def frame_dependence(enhancer, features: dict, rng: np.random.Generator, trials: int = 2) -> float:
    """How much ``enhancer``'s output depends on the keypoint frame alone: the same image's
    features, their geometry inputs moved by a random similarity (:func:`~descpp.inputs.jitter_geometry`;
    the image, the descriptors and the Z-order unchanged), as :func:`~descpp.matching.output_change`. 0 for raw
    descriptors, which do not see the frame; everything above 0 differs between two views of a
    scene for no reason in the scene."""
    desc, geo, _ = enhancer.prepare(features)
    if len(desc) == 0:
        return 0.0
    base = enhancer.run(desc, geo)
    return float(np.mean([output_change(base, enhancer.run(desc, jitter_geometry(geo, enhancer.config, rng)),
                                        enhancer.config.binary) for _ in range(trials)]))


def order_dependence(enhancer, features: dict, rng: np.random.Generator, trials: int = 2) -> float:
    """How much ``enhancer``'s output depends on the order of the keypoint sequence alone: the same
    features and geometry inputs, the rows in the Z-order of a randomly moved pixel frame
    (:func:`~descpp.inputs.jittered_zorder`: the order another view of the scene may give them),
    as :func:`~descpp.matching.output_change` with the rows matched up again. 0 for a network that reads every
    keypoint on its own; the causal Mamba scan reads the keypoints before it in the sequence."""
    desc, geo, perm = enhancer.prepare(features)
    if len(desc) == 0:
        return 0.0
    base = enhancer.run(desc, geo)
    xy = np.asarray(features["keypoints"], np.float64)
    values = []
    for _ in range(trials):
        order = jittered_zorder(xy, rng)
        d, g = reorder_rows(desc, geo, perm, order)
        back = inverse_permutation(order)[perm]  # row i of the Z-ordered inputs is row back[i] here
        values.append(output_change(base, enhancer.run(d, g)[back], enhancer.config.binary))
    return float(np.mean(values))


def worst_delta(results: dict, method: str) -> float:
    """The most negative MMA@3 change of ``method`` against its raw extractor over all rows."""
    return float(min(results["methods"][method]["delta3"]))


def markdown_table(results: dict, t: int = 3) -> str:
    """One row per change: MMA@t of every method, enhanced ones with their change against raw
    (at t = 3, ± its standard error over the photos)."""
    i = results["thresholds"].index(t)
    names = list(results["methods"])
    head = "| change | " + " | ".join(names) + " |"
    lines = [head, "|" + "---|" * (len(names) + 1)]
    for r, row in enumerate(results["rows"]):
        cells = []
        for name in names:
            e = results["methods"][name]
            v = e["mma"][r][i]
            se = e.get("delta3_se")
            cells.append(f"{v:.3f}" if not e["enhanced"] or t != 3 else
                         f"{v:.3f} ({e['delta3'][r]:+.3f}" + (f" ± {se[r]:.3f})" if se else ")"))
        lines.append(f"| {row['label']} | " + " | ".join(cells) + " |")
    for key, label in (("frame_dependence", "the keypoint frame moves"), ("order_dependence", "the sequence order changes")):
        lines.append(f"| output change when only {label} | " + " | ".join(
            "0" if not results["methods"][n]["enhanced"] else "-" if results["methods"][n].get(key) is None
            else f"{results['methods'][n][key]:.4f}" for n in names) + " |")
    return "\n".join(lines)


def plot_invariance(results: dict, out: str | Path, t: int = 3):
    """One panel per family: MMA@t against the change's strength, raw dashed, enhanced solid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i = results["thresholds"].index(t)
    families = [f for f in FAMILIES if any(r["family"] == f for r in results["rows"])]
    fig, axes = plt.subplots(1, len(families), figsize=(3.6 * len(families), 3.6), sharey=True, squeeze=False)
    for ax, fam in zip(axes[0], families):
        rows = [k for k, r in enumerate(results["rows"]) if r["family"] == fam]
        xs = [results["rows"][k]["value"] for k in rows]
        for name, e in results["methods"].items():
            ax.plot(xs, [e["mma"][k][i] for k in rows], "-" if e["enhanced"] else "--", marker="o", ms=3,
                    label=name)
        ax.set_title(fam)
        ax.set_xlabel({"zoom": "factor", "rotation": "degrees", "tilt": "degrees",
                       "photometric": "strength", "crop": "area kept"}[fam])
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"MMA@{t}")
    axes[0][-1].legend(loc="lower left", fontsize=7)
    fig.suptitle(f"{len(results['images'])} photos, one change at a time")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def methods_from_specs(specs, n_features: int | None = None, dtype: str = "auto",
                       roll_ensemble: int | None = None) -> list[Method]:
    """Parse ``--method`` values (:func:`~descpp.methods.parse_method`); ORB defaults to 3000
    keypoints as in ``eval hpatches``."""
    methods = [parse_method(s, n_features, dtype, roll_ensemble) for s in specs]
    for m in methods:
        if m.n_features is None and m.preset == "orb":
            m.n_features = 3000
    return methods
