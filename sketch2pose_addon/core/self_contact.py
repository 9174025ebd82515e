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
  ``refresh_every`` (10) iterations; each iteration picks the nearest partner among those pairs
  and differentiates the distances to it.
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
"""
from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import cKDTree

T_EUCL = 0.02           # m, Euclidean contact threshold
T_GEO = 0.30            # m, geodesic threshold (baked into the body asset's far mask)
T_ALIGN = 0.005         # m, normals are aligned for pairs this close (Müller: 5 mm)
ALPHA1 = 0.005
ALPHA2 = 0.005
BETA1 = 1.0
BETA2 = 0.04
INSIDE_OFFSET = 1e-3    # m, outward offset of a vertex before the inside test
CANDIDATE_RADIUS = 0.06  # m
CLOSE_K = 8             # vertices whose distances make a region's gap (``closing``)


# ----------------------------------------------------------------------------- geometry helpers

def unpack_far(packed, n: int | None = None) -> np.ndarray:
    """The geodesic-far bit matrix (``np.packbits`` rows) as a (Vc, Vc) bool array."""
    packed = np.asarray(packed)
    if packed.dtype == bool:
        return packed
    n = packed.shape[0] if n is None else n
    return np.unpackbits(packed, axis=1, count=n).astype(bool)


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals (B, V, 3) of a posed mesh, differentiable."""
    tri = vertices[:, faces]                                         # (B, F, 3, 3)
    fn = torch.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
    vn = torch.zeros_like(vertices)
    for k in range(3):
        vn = vn.index_add(1, faces[:, k], fn)
    return torch.nn.functional.normalize(vn, dim=-1, eps=1e-12)


def winding_numbers(points: torch.Tensor, triangles: torch.Tensor, chunk: int = 128) -> torch.Tensor:
    """Generalized winding numbers (Jacobson et al. 2013), brute force: points (N, 3),
    triangles (F, 3, 3) -> (N,). ~1 µs per point-triangle pair on one core."""
    out = []
    with torch.no_grad():
        for s in range(0, points.shape[0], chunk):
            p = points[s:s + chunk, None, None, :]                   # (n, 1, 1, 3)
            d = triangles[None] - p                                  # (n, F, 3, 3)
            a, b, c = d[:, :, 0], d[:, :, 1], d[:, :, 2]
            la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
            det = (a * torch.cross(b, c, dim=-1)).sum(-1)
            den = (la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la
                   + (c * a).sum(-1) * lb)
            out.append(torch.atan2(det, den).sum(-1) / (2 * math.pi))
    return torch.cat(out) if out else points.new_zeros(0)


def _embree_available() -> bool:
    try:
        import trimesh.ray
        return bool(getattr(trimesh.ray, "has_embree", False))
    except Exception:                                               # pragma: no cover
        return False


def inside_mask(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                method: str = "rays", partner: np.ndarray | None = None,
                normals: np.ndarray | None = None) -> np.ndarray:
    """Which ``points`` (N, 3) lie inside the closed mesh (vertices, faces).

    method: "winding" (brute-force generalized winding number > 0.5, exact reference),
    "rays" (ray parity with Embree via trimesh; without embreex falls back to "normal", or to
    "winding" when no partners are given),
    "normal" (behind the outward normal of ``partner`` vertex, the nearest far vertex of each
    point: cheapest, approximate; needs ``partner`` and ``normals``).
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, bool)
    if method == "rays" and not _embree_available():
        # without embreex trimesh's own ray caster needs rtree and is slow; brute-force
        # winding numbers cost seconds: fall back to the normal sign when it can be had
        method = "normal" if partner is not None and normals is not None else "winding"
    if method == "winding":
        tri = torch.as_tensor(np.asarray(vertices, np.float32)[np.asarray(faces)])
        wn = winding_numbers(torch.as_tensor(points, dtype=torch.float32), tri)
        return (wn > 0.5).numpy()
    if method == "rays":
        import trimesh
        mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
        return np.asarray(mesh.ray.contains_points(points), bool)
    if method == "normal":
        if partner is None or normals is None:
            raise ValueError("the 'normal' inside test needs partner vertices and normals")
        v = np.asarray(vertices, np.float64)
        return ((points - v[partner]) * normals[partner]).sum(-1) < 0
    raise ValueError(f"unknown inside test {method!r}")


def body_parts(weights) -> np.ndarray:
    """Part label (Vc,) per vertex: its dominant SMPL-X body joint (0..21); fingers count as
    the wrist, jaw and eyes as the head. Used to search contact candidates between parts."""
    w = np.asarray(weights, np.float64).copy()
    if w.shape[1] > 22:
        merge = {15: [22, 23, 24], 20: list(range(25, 40)), 21: list(range(40, 55))}
        for dst, src in merge.items():
            src = [j for j in src if j < w.shape[1]]
            w[:, dst] += w[:, src].sum(1)
        w = w[:, :22]
    return w.argmax(1)


# ----------------------------------------------------------------------------- the loss module

class SelfContactLoss:
    """E_cont3D on the contact mesh: ``loss(vertices (B, Vc, 3)) -> dict`` of scalar terms.

    faces (Fc, 3): contact-mesh triangles; far: (Vc, Vc) bool or packed bits (geodesic > 30 cm);
    valid (Vc,) bool: vertices allowed in contact terms (mouth cavity etc. False);
    regions: list of index arrays into the contact mesh, one per predicted contact region;
    region_labels: optional, per region a (Vc,) label array (e.g. the sketch bone of each
    vertex): a region vertex's partner must carry another label (a thigh does not touch itself).
    """

    def __init__(self, faces, far, valid=None, regions=(), *, parts=None,
                 radius: float = CANDIDATE_RADIUS, refresh_every: int = 10, inside: str = "auto",
                 max_region_vertices: int = 800, general: bool = True, region_labels=None):
        self.faces_np = np.asarray(faces, np.int64)
        self.faces = torch.as_tensor(self.faces_np)
        nv = int(self.faces_np.max()) + 1 if self.faces_np.size else 0
        self.far = unpack_far(far, None if np.asarray(far).dtype == bool else nv)
        self.nv = self.far.shape[0]
        self.valid = (np.ones(self.nv, bool) if valid is None
                      else np.asarray(valid, bool).reshape(self.nv))
        self.radius = float(radius)
        self.refresh_every = max(int(refresh_every), 1)
        self.inside = inside
        self.general = general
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
            keep = sub.any(1)                            # vertices with a far partner in the set
            if keep.any():
                self.regions.append((torch.as_tensor(idx[keep]),
                                     torch.as_tensor(sub[np.ix_(keep, keep)])))
        self._ok = np.flatnonzero(self.valid)
        # part pairs that hold geodesically far vertices: only those are searched
        self.parts = None
        if parts is not None:
            parts = np.asarray(parts).reshape(self.nv)
            labels = np.unique(parts[self._ok])
            self.parts = [self._ok[parts[self._ok] == p] for p in labels]
            self.part_pairs = []
            for a in range(len(labels)):
                far_a = self.far[self.parts[a]].any(0)
                self.part_pairs += [(a, b) for b in range(a + 1, len(labels))
                                    if far_a[self.parts[b]].any()]
        self.step = 0
        self._n_refresh = 0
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
        override = method
        vn = v.detach().double().numpy()
        st = {"cand": torch.zeros(0, dtype=torch.long)}
        if self.general:
            pi, pj = self._close_pairs(vn)
            far = self.far[pi, pj]
            pi, pj = pi[far], pj[far]
            ii, jj = np.concatenate([pi, pj]), np.concatenate([pj, pi])
            cand, inv = np.unique(ii, return_inverse=True)
            inside = np.zeros(len(cand), bool)
            sub_faces = np.zeros(0, np.int64)
            if len(cand):
                # normals only where they are read: faces around candidates and partners
                touched = np.zeros(self.nv, bool)
                touched[cand] = True
                sub_faces = np.flatnonzero(touched[self.faces_np].any(1))
                normals = vertex_normals(v.detach()[None], self.faces[sub_faces])[0].numpy()
                pts = vn[cand] + INSIDE_OFFSET * normals[cand]
                # "auto": exact ray parity on the first refresh (the rough fit may hold deep
                # interpenetrations), then the nearest-far-vertex normal sign, which agrees
                # near the surface where the later iterations keep the candidates
                method = override or self.inside
                if method == "auto":
                    method = "rays" if self._n_refresh == 0 else "normal"
                if method == "rays" and not _embree_available():
                    method = "normal"
                partner = None
                if method == "normal":
                    d = np.linalg.norm(vn[ii] - vn[jj], axis=1)
                    order = np.lexsort((d, inv))
                    first = np.r_[True, inv[order][1:] != inv[order][:-1]]
                    partner = jj[order][first]
                inside = inside_mask(vn, self.faces_np, pts, method, partner, normals)
            if override is None:
                self._n_refresh += 1
            st.update(cand=torch.as_tensor(cand), inv=torch.as_tensor(inv),
                      jj=torch.as_tensor(jj), ii=torch.as_tensor(ii),
                      inside=torch.as_tensor(inside),
                      faces=self.faces[torch.as_tensor(sub_faces)])
        regs = []
        with torch.no_grad():
            for idx, far in self.regions:
                d = torch.cdist(v[idx], v[idx])
                d = d.masked_fill(~far, float("inf"))
                regs.append(idx[d.argmin(1)])
        st["region_partner"] = regs
        return st

    def _close_pairs(self, vn: np.ndarray):
        """Vertex pairs (i, j) closer than ``radius`` (valid vertices). With parts: only pairs
        between two different parts (a rigid part cannot touch itself farther than 30 cm
        away), the parts' bounding boxes pruning the search."""
        r = self.radius
        if self.parts is None:
            ok = self._ok
            pairs = cKDTree(vn[ok]).query_pairs(r, output_type="ndarray")
            return ok[pairs[:, 0]], ok[pairs[:, 1]]
        lo = np.array([vn[p].min(0) for p in self.parts]) - r
        hi = np.array([vn[p].max(0) for p in self.parts]) + r
        out_i, out_j = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
        for a, b in self.part_pairs:
            if (lo[a] > hi[b]).any() or (lo[b] > hi[a]).any():
                continue
            pa, pb = self.parts[a], self.parts[b]
            pa = pa[((vn[pa] >= lo[b]) & (vn[pa] <= hi[b])).all(1)]
            pb = pb[((vn[pb] >= lo[a]) & (vn[pb] <= hi[a])).all(1)]
            if len(pa) == 0 or len(pb) == 0:
                continue
            m = cKDTree(vn[pa]).sparse_distance_matrix(cKDTree(vn[pb]), r,
                                                       output_type="ndarray")
            out_i.append(pa[m["i"]])
            out_j.append(pb[m["j"]])
        return np.concatenate(out_i), np.concatenate(out_j)

    def __call__(self, vertices: torch.Tensor) -> dict:
        return self.loss(vertices)

    def loss(self, vertices: torch.Tensor) -> dict:
        """Terms summed over the batch: contact_set (L_C~), pull (L_C), push (L_P),
        align (L_A) and their sum ``total`` (unweighted: the caller applies lambda_3D)."""
        if vertices.dim() == 2:
            vertices = vertices[None]
        if self._state is None or self.step % self.refresh_every == 0 \
                or len(self._state) != len(vertices):
            self._state = [self._refresh(v) for v in vertices]
        self.step += 1
        zero = vertices.sum() * 0.0
        terms = {k: zero for k in ("contact_set", "pull", "push", "align")}
        for v, st in zip(vertices, self._state):
            for (idx, _), partner in zip(self.regions, st["region_partner"]):
                fg = (v[idx] - v[partner]).norm(dim=-1)
                terms["contact_set"] = terms["contact_set"] + torch.tanh(fg).mean()
            if not self.general or len(st["cand"]) == 0:
                continue
            cand, inv, ii, jj = st["cand"], st["inv"], st["ii"], st["jj"]
            with torch.no_grad():                        # nearest far partner among the pairs
                d = (v[ii] - v[jj]).norm(dim=-1)
                dmin = torch.full((len(cand),), float("inf")).scatter_reduce(
                    0, inv, d, "amin", include_self=True)
                hit = d <= dmin[inv]
                pidx = torch.full((len(cand),), len(ii), dtype=torch.long).scatter_reduce(
                    0, inv[hit], torch.arange(len(ii))[hit], "amin", include_self=True)
            partner = jj[pidx]
            fg = (v[cand] - v[partner]).norm(dim=-1)
            inside = st["inside"]
            contact = fg.detach() < T_EUCL
            outside_c = contact & ~inside
            terms["pull"] = terms["pull"] + ALPHA1 * (torch.tanh(fg[outside_c] / ALPHA2) ** 2).sum()
            terms["push"] = terms["push"] + BETA1 * (torch.tanh(fg[inside] / BETA2) ** 2).sum()
            close = fg.detach() < T_ALIGN
            if close.any():
                n = vertex_normals(v[None], st["faces"])[0]
                terms["align"] = terms["align"] + (
                    1 + (n[cand[close]] * n[partner[close]]).sum(-1)).sum()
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
        return total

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

    def contact_state(self, vertices: torch.Tensor) -> dict:
        """Diagnostics for one posed mesh (Vc, 3): vertices in contact and inside (numpy;
        exact inside test). Leaves the optimisation state alone."""
        st = self._refresh(vertices.detach(), method="rays")
        v = vertices.detach()
        incontact = np.zeros(self.nv, bool)
        inside = np.zeros(self.nv, bool)
        if self.general and len(st["cand"]):
            d = (v[st["ii"]] - v[st["jj"]]).norm(dim=-1)
            dmin = torch.full((len(st["cand"]),), float("inf")).scatter_reduce(
                0, st["inv"], d, "amin", include_self=True)
            incontact[st["cand"].numpy()] = (dmin < T_EUCL).numpy()
            inside[st["cand"].numpy()] = st["inside"].numpy()
        return {"in_contact": incontact, "inside": inside}
