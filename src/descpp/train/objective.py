"""One training pair's network inputs and loss: the FastAP booster (the paper's) plus the optional
softmax, unmatched and roll terms, for both directions of the pair."""
from __future__ import annotations

import time
from contextlib import nullcontext

import numpy as np
import torch

from ..inputs import (jitter_geometry, jitter_scale, jitter_zoom, jittered_zorder, prepare_inputs, reorder_rows,
                      roll_geometry, zoom_geometry)
from ..model.descpp import straight_through_sign
from ..roll_ensemble import with_roll_ensemble
from .loss import (booster_terms, make_labels, pair_ap, pair_nce, soft_output_change, unmatched_excess,
                   unmatched_mutual, unmatched_nce)

# Per-anchor sums a pair reports (divide by the anchor count for means): AP of the enhanced
# descriptors as trained, of the raw ones, booster term, softmax term, AP of the binarised output,
# the unmatched term, the roll term (summed over keypoints).
STAT_KEYS = ("ap", "ap_orig", "boost", "nce", "ap_sign", "unmatched", "roll")


def pair_inputs(pair, config, rng=None, order_rng=None, roll_rng=None, scale_rng=None, max_scale: float = 1.0,
                zoom_rng=None, max_zoom: float = 1.0):
    """Network inputs of both views in Z-order and the labels of both directions.

    Returns ``((desc_a, geo_a), (desc_b, geo_b), labels_ab, labels_ba)``: (N, D) / (N, G) float
    tensors and :class:`~descpp.train.loss.Labels` with anchors in the Z-ordered rows. With ``rng``
    (a numpy Generator) each view's geometry inputs are jittered independently
    (:func:`descpp.inputs.jitter_geometry`); with ``order_rng`` each view's rows are in the
    Z-order of an independently moved pixel frame (:func:`descpp.inputs.jittered_zorder`), as
    two views of a scene order their keypoints differently. With ``roll_rng`` both views' geometry
    inputs are under one roll of the keypoint frame, uniform over the circle
    (:func:`descpp.inputs.roll_geometry`): the pair as a rolled camera would see it, so the network
    learns to work in every rolled frame without learning, as with ``rng``, that positions carry
    nothing (the model card's segment 8: it does not make a roll ensemble keep the gain). With
    ``scale_rng`` each view's scale inputs are times their own factor within [1 / max_scale,
    max_scale] (:func:`descpp.inputs.jitter_scale`); with ``zoom_rng`` each view's positions and
    scales are, within [1 / max_zoom, max_zoom] (:func:`descpp.inputs.jitter_zoom`). The labels, which come from the keypoints
    themselves, follow the rows.
    """
    da, ga, pa = prepare_inputs(config, pair.feats_a)
    db, gb, pb = prepare_inputs(config, pair.feats_b)
    if order_rng is not None:
        oa, ob = (jittered_zorder(f["keypoints"], order_rng) for f in (pair.feats_a, pair.feats_b))
        (da, ga), (db, gb) = reorder_rows(da, ga, pa, oa), reorder_rows(db, gb, pb, ob)
        pa, pb = oa, ob
    if rng is not None:
        ga, gb = jitter_geometry(ga, config, rng), jitter_geometry(gb, config, rng)
    if scale_rng is not None:
        ga, gb = jitter_scale(ga, config, scale_rng, max_scale), jitter_scale(gb, config, scale_rng, max_scale)
    if zoom_rng is not None:
        ga, gb = jitter_zoom(ga, config, zoom_rng, max_zoom), jitter_zoom(gb, config, zoom_rng, max_zoom)
    if roll_rng is not None:
        theta = roll_rng.uniform(-np.pi, np.pi)
        ga, gb = roll_geometry(ga, config, theta), roll_geometry(gb, config, theta)
    wab, vab = pair.warp_ab()
    wba, vba = pair.warp_ba()
    t = torch.from_numpy
    kpa, kpb = t(pair.feats_a["keypoints"][pa]).float(), t(pair.feats_b["keypoints"][pb]).float()
    lab_ab = make_labels(t(wab[pa]), t(vab[pa]), kpb)
    lab_ba = make_labels(t(wba[pb]), t(vba[pb]), kpa)
    return (t(da), t(ga)), (t(db), t(gb)), lab_ab, lab_ba


def pair_objective(model, views, cfg, device, timings: dict | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Summed per-anchor loss of one pair (both directions) and its :data:`STAT_KEYS` sums.

    ``cfg`` is a :class:`~descpp.train.config.TrainConfig` (loss options, bf16 autocast);
    ``timings``, when given, gains the seconds of the network's forward (``forward``) and of the
    loss terms (``loss``).
    """
    t0 = time.perf_counter()
    (da, ga), (db, gb), lab_ab, lab_ba = views
    da, ga, db, gb = (x.to(device) for x in (da, ga, db, gb))
    binary = model.config.binary
    ctx = torch.autocast(device.type, dtype=torch.bfloat16) if cfg.autocast_bf16(device) else nullcontext()
    with ctx:
        net = with_roll_ensemble(model, model.config)
        ea, eb = net(da, ga).float(), net(db, gb).float()
        if cfg.roll_weight:  # the roll (and zoom) is drawn from torch's generator, which checkpoints keep
            theta = float(torch.rand(()) * 2 * np.pi - np.pi)
            moved = roll_geometry(ga, model.config, theta)
            if cfg.roll_zoom > 1:
                moved = zoom_geometry(moved, model.config, float(cfg.roll_zoom ** (torch.rand(()) * 2 - 1)))
            rolled = net(da, moved).float()
    loss = ea.new_zeros(())
    stats = dict.fromkeys(STAT_KEYS, 0.0)
    if cfg.roll_weight:  # on the tanh values: the sign has no gradient to move
        roll = soft_output_change(ea, rolled, binary).sum()
        loss = loss + cfg.roll_weight * roll
        stats["roll"] = float(roll.detach())
    if binary and cfg.binary_loss == "ste":
        ea, eb = straight_through_sign(ea), straight_through_sign(eb)
    t1 = time.perf_counter()
    for (x, y, ox, oy), lab in (((ea, eb, da, db), lab_ab), ((eb, ea, db, da), lab_ba)):
        lab = lab.to(device)
        if cfg.unmatched_weight:
            if cfg.unmatched_term == "margin":
                un = unmatched_nce(x, y, lab, binary, cfg.nce_temperature, cfg.unmatched_margin).sum()
            else:
                term = unmatched_excess if cfg.unmatched_term == "excess" else unmatched_mutual
                un = term(x, y, ox, oy, lab, binary, cfg.nce_temperature).sum()
            loss = loss + cfg.unmatched_weight * un
            stats["unmatched"] += float(un.detach())
        if len(lab.anchors) == 0:
            continue
        ap_e = pair_ap(x, y, lab, binary, cfg.loss_bins)
        with torch.no_grad():
            ap_o = pair_ap(ox, oy, lab, binary, cfg.loss_bins)
            ap_s = pair_ap(x.sign(), y.sign(), lab, True, cfg.loss_bins) \
                if binary and cfg.binary_loss == "tanh" else ap_e
        ap_term, boost = booster_terms(ap_e, ap_o)
        loss = loss + ap_term.sum() + cfg.boost_weight * boost.sum()
        nce = pair_nce(x, y, lab, binary, cfg.nce_temperature).sum() if cfg.nce_weight else loss.new_zeros(())
        loss = loss + cfg.nce_weight * nce
        for k, v in zip(STAT_KEYS, (ap_e.sum(), ap_o.sum(), boost.sum(), nce, ap_s.sum())):
            stats[k] += float(v.detach())
    if timings is not None:
        timings["forward"] = timings.get("forward", 0.0) + t1 - t0
        timings["loss"] = timings.get("loss", 0.0) + time.perf_counter() - t1
    return loss, stats
