"""Self-contact terms of Müller et al. 2021, as the paper's Appendix A uses them (E_cont3D).

All of it works on the body's decimated, watertight *contact mesh* (``BodyModel.contact_faces``,
~6k vertices) in metres:

- Self-contact (Def. A.1): vertices v_i, v_j are in contact when ``|v_i - v_j| < 2 cm`` and their
  geodesic distance is > 30 cm (the body asset stores the latter as a packed bit matrix).
- ``f_g(v_i)``: Euclidean distance from v_i to the nearest geodesically-far vertex.
- L_C~ = mean over a predicted contact set of ``tanh f_g`` — as in the released code of both
  papers, the partner v_j is searched *inside the same predicted set* (a region's vertices are to
  touch each other, e.g. a wrist the knee it is drawn on).
- L_C = a1 * sum tanh^2(f_g / a2) over vertices in contact or inside (outside ones: pulled),
  L_P = b1 * sum tanh^2(f_g / b2) over vertices inside the mesh (pushed out),
  L_A = sum (1 + <N_i, N_j>) over vertex pairs in close contact (< 5 mm, as Müller's code;
  normals opposed).
  a1 = a2 = 0.005, b1 = 1, b2 = 0.04 (Müller's defaults; the paper's total weight 0.06 is applied
  by the caller).

Deviations, for speed (the paper spends 90 % of 90 s on a GPU in winding numbers):
- No HD resampling: the terms run on the contact mesh's vertices.
- ``f_g`` is only evaluated where it can matter: candidate pairs (geodesically far, closer than
  ``radius`` = 6 cm; tanh^2(f/0.04) is nearly flat beyond) are found with k-d trees on the
  detached vertices, between body parts (dominant skinning joint; a rigid part cannot touch
  itself 30 cm away) whose inflated bounding boxes overlap, and refreshed every
  ``refresh_every`` (10) iterations. A refresh keeps each candidate's ``max_partners`` (16)
  nearest far vertices (a k-nearest query between parts whose vertices are all far apart, a
  tested radius search between adjacent ones): on the refresh the terms equal those over every
  pair within the radius; each iteration picks the nearest partner among the kept ones and
  differentiates the distance to it. All the vertices an iteration reads are gathered once,
  and the normals of L_A come from the faces around the pairs in close contact only.
- The inside test selects a set and needs no gradient: it runs on the candidate vertices only, on
  points offset 1 mm along their outward normal (so a vertex's own surface does not count; as
  Müller offsets the HD points). ``inside="auto"`` (default): Embree ray parity (``trimesh`` +
  ``embreex``; 100 % agreement with winding numbers on the benchmark poses) on the first
  refresh, where the rough fit may hold deep interpenetrations, then the sign of the nearest
  far vertex's normal (98-100 % agreement, it misses only deep vertices). ``winding_numbers``
  (brute force, torch) is the exact reference. ``tests/bench/bench_self_contact.py`` measures
  agreement and speed of the three.
- Müller's filtering of the template's own self-intersections is not needed: the free body's
  rest, arms-down and sitting poses have no inside vertex.

By job: ``contact_search.FarPairSearch`` finds the candidate pairs and tests inside;
``ContactRegions`` holds the predicted regions and the hands drawn touching and measures their
gaps; ``SelfContactLoss`` is the terms over both, refreshed every few iterations.
``HandPushOut`` is L_P alone between the forearms / hands and the rest of the body: the fit
runs it where no contact is closed and a hand would otherwise end inside the body
(``pipeline.fit_and_push_out``).
"""
from __future__ import annotations

import numpy as np
import torch

from .contact_search import (CANDIDATE_RADIUS, MAX_PARTNERS, FarPairSearch, body_parts,
                             normals_at)

T_EUCL = 0.02           # m, Euclidean contact threshold
T_GEO = 0.30            # m, geodesic threshold (baked into the body asset's far mask)
T_ALIGN = 0.005         # m, normals are aligned for pairs this close (Müller: 5 mm)
ALPHA1 = 0.005
ALPHA2 = 0.005
BETA1 = 1.0
BETA2 = 0.04
CLOSE_K = 8             # vertices whose distances make a region's gap (``closing``)


def _nearest_far(sub: torch.Tensor, o: int, nbr: torch.Tensor):
    """f_g of the candidates: ``sub`` holds, from ``o`` on, the candidates (C) then their kept
    partners (C * K, ``nbr``'s rows); returns each candidate's distance to the nearest of its
    partners and that partner's column (C,), (C,)."""
    c, k = nbr.shape
    return (sub[o:o + c, None] - sub[o + c:].view(c, k, 3)).norm(dim=-1).min(1)


def _push_term(fg: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """L_P: b1 * sum tanh^2(f_g / b2) over the candidates inside the body."""
    return BETA1 * (torch.tanh(fg / BETA2) ** 2 * inside).sum()


# ----------------------------------------------------------------------------- the loss module


class ContactRegions:
    """The predicted contact regions and the hands drawn touching, on the contact mesh: their
    vertex sets and how far each is from closed (``closing``, ``region_gaps``,
    ``region_scores``, ``hand_gaps``). Reads ``far`` and ``valid`` (``FarPairSearch``)."""

    def set_regions(self, regions, hand_sets=(), region_labels=None, ends=None,
                    max_region_vertices: int = 800):
        """regions: index arrays into the contact mesh, one per predicted contact region;
        region_labels: optional, per region a (Vc,) label array (e.g. the sketch bone of each
        vertex): a region vertex's partner must carry another label (a thigh does not touch
        itself); ends (Vc,) bool: one of each pair on a limb's end; hand_sets: (hand vertices,
        the region's vertices off that arm) per hand drawn touching."""
        self.regions = []
        for ri, r in enumerate(regions):
            idx = np.unique(np.asarray(r, np.int64))
            idx = idx[self.valid[idx]]
            if len(idx) > max_region_vertices:          # even subsample keeps the cost bounded
                idx = idx[np.linspace(0, len(idx) - 1, max_region_vertices).round().astype(int)]
            sub = self.far[np.ix_(idx, idx)]
            if region_labels is not None:               # partners only on another label
                lab = np.asarray(region_labels[ri])
                sub = sub & (lab[idx][:, None] != lab[idx][None, :])
            if ends is not None:                         # one of the two on a limb's end
                e = np.asarray(ends, bool)[idx]
                sub = sub & (e[:, None] | e[None, :])
            keep = sub.any(1)                            # vertices with a far partner in the set
            if keep.any():
                self.regions.append((torch.as_tensor(idx[keep]),
                                     torch.as_tensor(sub[np.ix_(keep, keep)])))
        # a hand drawn touching: (hand vertices, the region's vertices off that arm, far mask)
        self.hand_sets = []
        for hand, others in hand_sets:
            hand = np.unique(np.asarray(hand, np.int64))
            others = np.unique(np.asarray(others, np.int64))
            hand, others = hand[self.valid[hand]], others[self.valid[others]]
            if len(others) > max_region_vertices:
                others = others[np.linspace(0, len(others) - 1,
                                            max_region_vertices).round().astype(int)]
            sub = self.far[np.ix_(hand, others)] if len(hand) and len(others) else None
            if sub is not None and sub.any():
                keep = sub.any(1)
                self.hand_sets.append((torch.as_tensor(hand[keep]), torch.as_tensor(others),
                                       torch.as_tensor(sub[keep])))

    def region_partners(self, v: torch.Tensor) -> list:
        """Per region, each vertex's nearest geodesically-far vertex of the region (no
        gradient)."""
        regs = []
        with torch.no_grad():
            for idx, far in self.regions:
                d = torch.cdist(v[idx], v[idx])
                d = d.masked_fill(~far, float("inf"))
                regs.append(idx[d.argmin(1)])
        return regs

    def _hand_closing(self, v: torch.Tensor, k: int = CLOSE_K) -> torch.Tensor:
        """Sum over the hands drawn touching of g^2, g the mean of the k smallest distances
        from a hand vertex to the nearest far vertex of its region off that arm: a region over
        a hand and the torso is otherwise closed as well by the elbow touching the waist."""
        total = v.sum() * 0.0
        for hand, others, far in self.hand_sets:
            d = torch.cdist(v[hand], v[others]).masked_fill(~far, float("inf")).amin(1)
            total = total + torch.topk(d, min(k, len(d)), largest=False).values.mean() ** 2
        return total

    def hand_gaps(self, vertices: torch.Tensor) -> list:
        """Per hand drawn touching, its gap (m) to its region off that arm (no gradient)."""
        v = vertices.detach().reshape(-1, 3)
        with torch.no_grad():
            return [float(torch.cdist(v[h], v[o]).masked_fill(~f, float("inf")).min())
                    for h, o, f in self.hand_sets]

    def region_gaps(self, vertices: torch.Tensor) -> list:
        """Per predicted region of one posed mesh (Vc, 3): (gap metres, vertex i, vertex j),
        the closest geodesically-far pair in the region (exact search, no gradient)."""
        v = vertices.detach().reshape(-1, 3)
        out = []
        with torch.no_grad():
            for idx, far in self.regions:
                d = torch.cdist(v[idx], v[idx]).masked_fill(~far, float("inf"))
                flat = int(torch.argmin(d))
                a, b = divmod(flat, len(idx))
                out.append((float(d[a, b]), int(idx[a]), int(idx[b])))
        return out

    def region_scores(self, vertices: torch.Tensor) -> torch.Tensor:
        """L_C~ of each posed mesh in a batch (B, Vc, 3) -> (B,), no gradient, no state: e.g.
        to choose among rough-fit candidates (depth flips) the one whose regions touch."""
        if vertices.dim() == 2:
            vertices = vertices[None]
        out = torch.zeros(len(vertices))
        with torch.no_grad():
            for idx, far in self.regions:
                v = vertices[:, idx]
                d = torch.cdist(v, v).masked_fill(~far, float("inf")).amin(2)
                out += torch.tanh(d).mean(1)
        return out


class SelfContactLoss(FarPairSearch, ContactRegions):
    """E_cont3D on the contact mesh: ``loss(vertices (B, Vc, 3)) -> dict`` of scalar terms.

    faces (Fc, 3): contact-mesh triangles; far: (Vc, Vc) bool or packed bits (geodesic > 30 cm);
    valid (Vc,) bool: vertices allowed in contact terms (mouth cavity etc. False);
    regions: list of index arrays into the contact mesh, one per predicted contact region;
    region_labels: optional, per region a (Vc,) label array (e.g. the sketch bone of each
    vertex): a region vertex's partner must carry another label (a thigh does not touch itself).
    """

    def __init__(self, faces, far, valid=None, regions=(), *, parts=None,
                 radius: float = CANDIDATE_RADIUS, refresh_every: int = 10, inside: str = "auto",
                 max_region_vertices: int = 800, general: bool = True, region_labels=None,
                 max_partners: int | None = MAX_PARTNERS, hand_sets=(), ends=None):
        FarPairSearch.__init__(self, faces, far, valid, parts=parts, radius=radius,
                               inside=inside, max_partners=max_partners)
        self.refresh_every = max(int(refresh_every), 1)
        self.general = general
        self.set_regions(regions, hand_sets, region_labels, ends, max_region_vertices)
        self.step = 0
        self._state = None

    @classmethod
    def for_body(cls, body, regions=(), **kw) -> "SelfContactLoss":
        """The terms on a ``BodyModel``'s contact mesh (faces, far mask, mask, parts)."""
        far = body.contact_geodesic_far
        far = far.numpy() if isinstance(far, torch.Tensor) else np.asarray(far)
        return cls(body.contact_faces.numpy(), far, body.contact_mask.numpy(), regions,
                   parts=body_parts(body.lbs_weights[body.contact_vertices].numpy()), **kw)

    # -- candidate sets, refreshed every few iterations, no gradient
    def reset(self):
        self.step, self._state, self._n_refresh = 0, None, 0

    def _refresh(self, v: torch.Tensor, method: str | None = None) -> dict:
        vn = v.detach().double().numpy()
        st = {"cand": torch.zeros(0, dtype=torch.long)}
        if self.general:
            st.update(self.candidates(v, vn, method))
        regs = self.region_partners(v)
        st["region_partner"] = regs
        # every vertex the terms read, in one gather per iteration: each region and its
        # partners, then the candidates and their kept partners
        parts = [x for (idx, _), pr in zip(self.regions, regs) for x in (idx, pr)]
        if self.general:
            parts += [st["cand"], st["nbr"].reshape(-1)]
        st["gather"] = torch.cat(parts) if parts else torch.zeros(0, dtype=torch.long)
        return st

    def __call__(self, vertices: torch.Tensor) -> dict:
        return self.loss(vertices)

    def _step(self, vertices: torch.Tensor) -> torch.Tensor:
        """One optimisation step's bookkeeping: (Vc, 3) -> (1, Vc, 3), the candidate sets
        refreshed every ``refresh_every`` steps (or for a new batch size)."""
        if vertices.dim() == 2:
            vertices = vertices[None]
        if self._state is None or self.step % self.refresh_every == 0 \
                or len(self._state) != len(vertices):
            self._state = [self._refresh(v) for v in vertices]
        self.step += 1
        return vertices

    def loss(self, vertices: torch.Tensor) -> dict:
        """Terms summed over the batch: contact_set (L_C~), pull (L_C), push (L_P),
        align (L_A) and their sum ``total`` (unweighted: the caller applies lambda_3D); also
        ``closing`` (the regions' squared gaps, as ``closing``; not in ``total``)."""
        vertices = self._step(vertices)
        zero = vertices.sum() * 0.0
        terms = {k: zero for k in ("contact_set", "pull", "push", "align", "closing")}
        for v, st in zip(vertices, self._state):
            sub = v[st["gather"]]
            o = 0
            for idx, _ in self.regions:
                n = len(idx)
                fg = (sub[o:o + n] - sub[o + n:o + 2 * n]).norm(dim=-1)
                o += 2 * n
                terms["contact_set"] = terms["contact_set"] + torch.tanh(fg).mean()
                g = torch.topk(fg, min(CLOSE_K, n), largest=False).values.mean()
                terms["closing"] = terms["closing"] + g ** 2
            terms["closing"] = terms["closing"] + self._hand_closing(v)
            if not self.general or len(st["cand"]) == 0:
                continue
            cand, nbr, inside = st["cand"], st["nbr"], st["inside"]
            fg, which = _nearest_far(sub, o, nbr)
            free = fg.detach()
            pull = (free < T_EUCL) & ~inside              # in contact, outside: pulled
            terms["pull"] = terms["pull"] + ALPHA1 * (
                torch.tanh(fg / ALPHA2) ** 2 * pull).sum()
            terms["push"] = terms["push"] + _push_term(fg, inside)
            close = free < T_ALIGN
            if close.any():
                i = cand[close]
                j = nbr[close].gather(1, which[close, None])[:, 0]
                n = normals_at(v, torch.cat([i, j]), self._vf, self._faces_pad)
                terms["align"] = terms["align"] + (1 + (n[:len(i)] * n[len(i):]).sum(-1)).sum()
        terms["total"] = terms["contact_set"] + terms["pull"] + terms["push"] + terms["align"]
        return terms

    def closing(self, vertices: torch.Tensor, k: int = CLOSE_K) -> torch.Tensor:
        """Sum over the predicted regions of g^2, g the mean of the k smallest distances from a
        region vertex to its nearest geodesically-far vertex of the same region (partners from
        the last refresh): the region's gap, which L_C~ (a mean of tanh over the whole region,
        so ~1/|region| per vertex) hardly closes. (B, Vc, 3) -> scalar, summed over the batch."""
        if vertices.dim() == 2:
            vertices = vertices[None]
        if self._state is None or len(self._state) != len(vertices):
            self._state = [self._refresh(v) for v in vertices]
        total = vertices.sum() * 0.0
        for v, st in zip(vertices, self._state):
            for (idx, _), partner in zip(self.regions, st["region_partner"]):
                fg = (v[idx] - v[partner]).norm(dim=-1)
                g = torch.topk(fg, min(k, len(fg)), largest=False).values.mean()
                total = total + g ** 2
            total = total + self._hand_closing(v, k)
        return total

    def contact_state(self, vertices: torch.Tensor) -> dict:
        """Diagnostics for one posed mesh (Vc, 3): vertices in contact and inside (numpy;
        exact inside test). Leaves the optimisation state alone."""
        st = self._refresh(vertices.detach(), method="rays")
        v = vertices.detach()
        incontact = np.zeros(self.nv, bool)
        inside = np.zeros(self.nv, bool)
        if self.general and len(st["cand"]):
            cand = st["cand"]
            dmin = (v[cand][:, None] - v[st["nbr"]]).norm(dim=-1).amin(1)
            incontact[cand.numpy()] = (dmin < T_EUCL).numpy()
            inside[cand.numpy()] = st["inside"].numpy()
        return {"in_contact": incontact, "inside": inside}


# ----------------------------------------------------------------------------- the hands' push-out
PUSH_OUT_PARTS = (18, 19, 20, 21)   # SMPL-X left/right elbow (the forearm's skin), wrist (hand)


class HandPushOut(SelfContactLoss):
    """Müller's push term L_P alone, for the forearms and hands: it keeps a hand out of the
    body in a fit that closes no contact (a hand that touches the body without a contact term
    has no push-out and sinks in). Candidates are searched only between those parts and the
    rest of the body; ``push(vertices)`` is L_P over them, ``hands_inside(vertices)`` the exact
    test (ray parity) of whether any of them lies inside the body."""

    @classmethod
    def for_body(cls, body, parts=PUSH_OUT_PARTS, **kw) -> "HandPushOut":
        loss = super().for_body(body, **kw)
        labels = body_parts(body.lbs_weights[body.contact_vertices].numpy())
        label_of = [labels[g[0]] for g in loss.parts]     # the part of each searched group
        keep = [n for n, (a, b, _) in enumerate(loss.part_pairs)
                if label_of[a] in parts or label_of[b] in parts]
        loss.part_pairs = [loss.part_pairs[n] for n in keep]
        loss._pair_a, loss._pair_b = loss._pair_a[keep], loss._pair_b[keep]
        return loss

    def push(self, vertices: torch.Tensor) -> torch.Tensor:
        """L_P over the forearm and hand candidates of posed contact meshes (B, Vc, 3) or
        (Vc, 3), summed over the batch (unweighted: the caller applies lambda_3D)."""
        vertices = self._step(vertices)
        total = vertices.sum() * 0.0
        for v, st in zip(vertices, self._state):
            if len(st["cand"]) == 0:
                continue
            fg, _ = _nearest_far(v[st["gather"]], 0, st["nbr"])   # no regions: candidates first
            total = total + _push_term(fg, st["inside"])
        return total

    def hands_inside(self, vertices: torch.Tensor) -> bool:
        """Whether a forearm or hand vertex of one posed contact mesh (Vc, 3) lies inside the
        body (exact inside test; the optimisation state is left alone)."""
        st = self._refresh(vertices.detach().reshape(-1, 3), method="rays")
        return bool(len(st["cand"]) and st["inside"].any())
