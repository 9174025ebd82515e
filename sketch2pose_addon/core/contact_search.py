"""Where the skin of a posed contact mesh can touch itself (Müller et al. 2021, Def. A.1): the
geometry the self-contact terms (``self_contact.py``) read.

- ``FarPairSearch``: the candidates, vertices with a geodesically-far vertex (> 30 cm along
  the body: the body asset's packed far matrix, ``unpack_far``) closer than ``radius``, each
  with its ``max_partners`` nearest such vertices (k-d trees between body parts whose grown
  boxes overlap), and whether each lies inside the body.
- The inside test (``inside_mask``): Embree ray parity, the sign of the nearest far vertex's
  normal, or generalized winding numbers (``winding_numbers``, brute force: the reference).
- Normals (``vertex_normals``, ``normals_at``) and the body parts (``body_parts``: the SMPL-X
  joint carrying each vertex's skin).
"""
from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import cKDTree

INSIDE_OFFSET = 1e-3    # m, outward offset of a vertex before the inside test
CANDIDATE_RADIUS = 0.06  # m
MAX_PARTNERS = 16       # nearest far vertices kept per candidate between refreshes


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


def _incidence(faces: np.ndarray, nv: int):
    """Vertex -> face table (Vc, D) padded with a degenerate face, and the faces (F + 1, 3) with
    that face appended: the normals of a few vertices without a scatter over the mesh."""
    flat = faces.reshape(-1)
    order = np.argsort(flat, kind="stable")
    vert, face = flat[order], order // 3
    counts = np.bincount(vert, minlength=nv)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    table = np.full((nv, max(int(counts.max(initial=0)), 1)), len(faces), np.int64)
    table[vert, np.arange(len(vert)) - start[vert]] = face
    pad = np.concatenate([faces, np.zeros((1, 3), np.int64)])
    return torch.as_tensor(table), torch.as_tensor(pad)


def normals_at(vertices: torch.Tensor, idx: torch.Tensor, table: torch.Tensor,
               faces_pad: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit normals (n, 3) of the posed mesh (Vc, 3) at the vertices idx (n,), from
    the faces around each (``_incidence``); equals ``vertex_normals`` there, differentiable."""
    tri = vertices[faces_pad[table[idx]]]                            # (n, D, 3, 3)
    fn = torch.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :], dim=-1)
    return torch.nn.functional.normalize(fn.sum(1), dim=-1, eps=1e-12)


_PART_PAIRS = {}        # (far matrix, parts, valid) -> _part_pairs (holds the matrix)


def _part_pairs(far: np.ndarray, parts: np.ndarray, ok: np.ndarray):
    """The searched part pairs: (a, b, None) when every vertex of part a is geodesically far
    from every vertex of part b (most: e.g. a hand and the head), (a, b, (sa, sb)) when only
    some are (adjacent parts, e.g. a thigh and the pelvis: sa, sb the vertices with a far vertex
    in the other part; the pairs found are tested). Returns (the parts' vertices, the pairs,
    the vertices by part, each part's start there, the pairs' a and b)."""
    labels = np.unique(parts[ok])
    groups = [ok[parts[ok] == p] for p in labels]
    pairs = []
    for a in range(len(labels)):
        pa = groups[a]
        block = far[pa]                                          # (|a|, Vc)
        far_any, far_all = block.any(0), block.all(0)
        for b in range(a + 1, len(labels)):
            pb = groups[b]
            hit = far_any[pb]
            if not hit.any():
                continue
            if far_all[pb].all():
                pairs.append((a, b, None))
                continue
            sb = pb[hit]
            pairs.append((a, b, (pa[block[:, sb].any(1)], sb)))
    return (groups, pairs, np.concatenate(groups),
            np.r_[0, np.cumsum([len(g) for g in groups])[:-1]],
            np.array([a for a, _, _ in pairs], np.int64),
            np.array([b for _, b, _ in pairs], np.int64))


class FarPairSearch:
    """Where two skins of one posed contact mesh can touch: the vertices with a geodesically-far
    vertex closer than ``radius`` (the candidates), each with its nearest such vertices, and
    whether each candidate lies inside the body. Searched between body parts (``parts``: the
    SMPL-X joint carrying each vertex; None: over the whole mesh) whose grown boxes overlap.

    faces (Fc, 3): contact-mesh triangles; far: (Vc, Vc) bool or packed bits (geodesic > 30 cm);
    valid (Vc,) bool: vertices allowed in contact terms (mouth cavity etc. False).
    """

    def __init__(self, faces, far, valid=None, *, parts=None, radius: float = CANDIDATE_RADIUS,
                 inside: str = "auto", max_partners: int | None = MAX_PARTNERS):
        self.faces_np = np.asarray(faces, np.int64)
        self.faces = torch.as_tensor(self.faces_np)
        nv = int(self.faces_np.max()) + 1 if self.faces_np.size else 0
        self.far = unpack_far(far, None if np.asarray(far).dtype == bool else nv)
        self.nv = self.far.shape[0]
        self._vf, self._faces_pad = _incidence(self.faces_np, self.nv)
        self.valid = (np.ones(self.nv, bool) if valid is None
                      else np.asarray(valid, bool).reshape(self.nv))
        self.radius = float(radius)
        self.inside = inside
        self.max_partners = None if max_partners is None else max(int(max_partners), 1)
        self._ok = np.flatnonzero(self.valid)
        # part pairs that hold geodesically far vertices: only those are searched (the same
        # for every sketch on a body: kept while its far matrix lives)
        self.parts = None
        if parts is not None:
            parts = np.asarray(parts).reshape(self.nv)
            key = (self.far.__array_interface__["data"][0], self.far.shape, self.far.strides,
                   parts.tobytes(), self.valid.tobytes())
            hit = _PART_PAIRS.get(key)
            if hit is None:
                hit = (self.far, _part_pairs(self.far, parts, self._ok))
                _PART_PAIRS.clear()                      # one body at a time
                _PART_PAIRS[key] = hit
            (self.parts, self.part_pairs, self._part_order, self._part_starts, self._pair_a,
             self._pair_b) = hit[1]
        self._n_refresh = 0

    def candidates(self, v: torch.Tensor, vn: np.ndarray, override: str | None = None) -> dict:
        """The candidates of the posed mesh ``v`` (Vc, 3) (``vn``: its detached float64 copy):
        ``cand`` (C,), ``nbr`` (C, K) their kept far partners, nearest first, and ``inside``
        (C,) bool. The inside test: ``override`` or ``self.inside``; "auto" is exact ray
        parity on the first search, then the nearest-far-vertex normal sign."""
        cand, nbr = self._partners(vn)
        inside = np.zeros(len(cand), bool)
        if len(cand):
            # normals only where they are read: at the candidates (their partners are
            # candidates too: the pairs are symmetric)
            normals = np.zeros((self.nv, 3))
            normals[cand] = normals_at(v.detach(), torch.as_tensor(cand), self._vf,
                                       self._faces_pad).double().numpy()
            pts = vn[cand] + INSIDE_OFFSET * normals[cand]
            # "auto": exact ray parity on the first refresh (the rough fit may hold deep
            # interpenetrations), then the nearest-far-vertex normal sign, which agrees
            # near the surface where the later iterations keep the candidates
            method = override or self.inside
            if method == "auto":
                method = "rays" if self._n_refresh == 0 else "normal"
            if method == "rays" and not _embree_available():
                method = "normal"
            partner = nbr[:, 0] if method == "normal" else None
            inside = inside_mask(vn, self.faces_np, pts, method, partner, normals)
        if override is None:
            self._n_refresh += 1
        return {"cand": torch.as_tensor(cand), "nbr": torch.as_tensor(nbr),
                "inside": torch.as_tensor(inside)}

    def _partners(self, vn: np.ndarray):
        """Candidates (C,): valid vertices with a geodesically-far vertex closer than
        ``radius``; and per candidate its nearest such vertices, nearest first (C, K), K =
        ``max_partners`` (None: all of them), a row with fewer repeating its nearest."""
        ii, jj, dd = self._close_pairs(vn)
        if len(ii) == 0:
            return np.zeros(0, np.int64), np.zeros((0, 1), np.int64)
        order = np.argsort(ii + dd / (2.0 * self.radius), kind="stable")  # by vertex, then d
        ii, jj = ii[order], jj[order]
        first = np.r_[True, ii[1:] != ii[:-1]]
        starts = np.flatnonzero(first)
        group = np.cumsum(first) - 1
        rank = np.arange(len(ii)) - starts[group]
        width = int(rank.max()) + 1
        if self.max_partners is not None:
            width = min(width, self.max_partners)
        keep = rank < width
        nbr = np.repeat(jj[starts][:, None], width, axis=1)
        nbr[group[keep], rank[keep]] = jj[keep]
        return ii[starts], nbr

    def _close_pairs(self, vn: np.ndarray):
        """Geodesically-far vertex pairs closer than ``radius`` among the valid vertices, both
        ways: (i, j, distance). With parts: only pairs between two different parts (a rigid
        part cannot touch itself farther than 30 cm away), the parts' bounding boxes pruning
        the search; between two parts whose vertices are all far apart, with ``max_partners``
        set, only each vertex's ``max_partners`` nearest in the other part (k-d tree k-nearest
        query: what ``_partners`` keeps of them is the same)."""
        r = self.radius
        if self.parts is None:
            ok = self._ok
            pairs = cKDTree(vn[ok]).query_pairs(r, output_type="ndarray")
            i, j = ok[pairs[:, 0]], ok[pairs[:, 1]]
            f = self.far[i, j]
            i, j = i[f], j[f]
            d = np.linalg.norm(vn[i] - vn[j], axis=1)
            return np.concatenate([i, j]), np.concatenate([j, i]), np.concatenate([d, d])
        k = self.max_partners
        pv = vn[self._part_order]
        lo = np.minimum.reduceat(pv, self._part_starts) - r
        hi = np.maximum.reduceat(pv, self._part_starts) + r
        apart = (lo[:, None] > hi[None]).any(-1)
        apart |= apart.T
        live = np.flatnonzero(~apart[self._pair_a, self._pair_b])
        if len(live) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        # which vertices lie in which part's (grown) box: the only ones searched against it
        boxes = np.unique(np.concatenate([self._pair_a[live], self._pair_b[live]]))
        inbox = np.zeros((self.nv, len(self.parts)), bool)
        inbox[:, boxes] = ((vn[:, None] >= lo[boxes]) & (vn[:, None] <= hi[boxes])).all(-1)
        trees = {}

        def tree(a):
            if a not in trees:
                trees[a] = cKDTree(vn[self.parts[a]])
            return trees[a]

        out_i, out_j, out_d = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)], [np.zeros(0)]
        for n in live:
            a, b, sub = self.part_pairs[n]
            pa, pb = (self.parts[a], self.parts[b]) if sub is None else sub
            pa, pb = pa[inbox[pa, b]], pb[inbox[pb, a]]
            if len(pa) == 0 or len(pb) == 0:
                continue
            if sub is None and k is not None:
                for src, dst in ((pa, b), (pb, a)):
                    kk = min(k, len(self.parts[dst]))
                    d, j = tree(dst).query(vn[src], k=kk, distance_upper_bound=r * (1 + 1e-9))
                    d, j = d.reshape(len(src), kk), j.reshape(len(src), kk)
                    hit = d <= r
                    out_i.append(np.broadcast_to(src[:, None], d.shape)[hit])
                    out_j.append(self.parts[dst][j[hit]])
                    out_d.append(d[hit])
                continue
            m = cKDTree(vn[pa]).sparse_distance_matrix(cKDTree(vn[pb]), r, output_type="ndarray")
            i, j, d = pa[m["i"]], pb[m["j"]], m["v"]
            if sub is not None:
                f = self.far[i, j]
                i, j, d = i[f], j[f], d[f]
            out_i += [i, j]
            out_j += [j, i]
            out_d += [d, d]
        return np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_d)
