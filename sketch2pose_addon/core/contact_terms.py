"""The contact terms of Eq. 4 for one sketch (paper Sec. 4.3 and Appendix A): E_cont3D on the
contact mesh (``self_contact.SelfContactLoss``), E_cont2D between the drawn bones' contact
points, and the regions' gaps; built by ``contacts.build_contact_terms``."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .joint_names import KEYPOINT_SMPLX_INDICES, SKETCH_BONE_INDICES, SMPLX_JOINT_NAMES

PAPER_FRAME_PX = 224.0          # the paper's EFT/SPIN input resolution
LAMBDA_3D = 0.06
LAMBDA_2D = 1e-3
LAMBDA_CLOSE = 20.0             # the regions' gaps, squared (metres): a 10 cm gap costs 0.2
PART_NAMES = SMPLX_JOINT_NAMES[:22]   # body parts = the SMPL-X joint carrying the skin
#                                       (``contact_search.body_parts``: a wrist has its hand)


@dataclass
class ContactTerms:
    """Contact terms of Eq. 4 for one sketch. ``loss_3d`` and ``loss_2d`` are unweighted
    (E_cont3D, E_cont2D); ``loss`` applies the paper's lambda_3D = 0.06, lambda_2D = 1e-3."""
    regions: list = field(default_factory=list)          # result.ContactRegion (kept ones)
    segments: list = field(default_factory=list)         # per region: list[BoneSegment]
    vertex_sets: list = field(default_factory=list)      # per region: contact-mesh indices
    dropped: list = field(default_factory=list)          # (ContactRegion, reason)
    suggested: list = field(default_factory=list)        # ContactRegion: peak under ``sure``
    rough_gaps: list = field(default_factory=list)       # per kept region: rough-fit gap (m)
    hand_sets: list = field(default_factory=list)        # (hand vertices, region off its arm)
    image_size: tuple = (0, 0)                            # (W, H)
    contact_vertices: torch.Tensor | None = None          # (Vc,) full-mesh indices
    self_contact: object = None                          # self_contact.SelfContactLoss
    pairs_2d: list = field(default_factory=list)         # (bone1, t1, bone2, t2, target (2,))
    lambda_3d: float = LAMBDA_3D
    lambda_2d: float = LAMBDA_2D
    lambda_close: float = LAMBDA_CLOSE
    part_of: np.ndarray | None = None                     # (Vc,) SMPL-X joint owning each vertex

    @property
    def empty(self) -> bool:
        return not self.regions

    @property
    def frame_scale(self) -> float:
        """Pixels of the original image -> pixels of the paper's 224-px frame."""
        return PAPER_FRAME_PX / max(max(self.image_size), 1)

    def contact_mesh_vertices(self, vertices: torch.Tensor) -> torch.Tensor:
        """(B, V, 3) full mesh (or (B, Vc, 3) contact mesh already) -> (B, Vc, 3)."""
        if vertices.dim() == 2:
            vertices = vertices[None]
        if self.contact_vertices is not None and vertices.shape[1] != len(self.contact_vertices):
            vertices = vertices[:, self.contact_vertices]
        return vertices

    def loss_3d_terms(self, vertices: torch.Tensor) -> dict:
        if self.empty or self.self_contact is None:
            z = vertices.sum() * 0.0
            return {"contact_set": z, "pull": z, "push": z, "align": z, "total": z}
        return self.self_contact.loss(self.contact_mesh_vertices(vertices))

    def loss_3d(self, vertices: torch.Tensor) -> torch.Tensor:
        """E_cont3D (Appendix A) of the posed mesh, summed over the batch."""
        return self.loss_3d_terms(vertices)["total"]

    def region_scores(self, vertices: torch.Tensor) -> torch.Tensor:
        """L_C~ per batch element (B,) of posed meshes (B, V, 3), no gradient: how far the
        regions are from touching; lets a caller pick among candidate poses."""
        if self.empty or self.self_contact is None:
            return torch.zeros(vertices.shape[0] if vertices.dim() == 3 else 1)
        return self.self_contact.region_scores(self.contact_mesh_vertices(vertices))

    def loss_2d(self, joints_viewer: torch.Tensor, to_pixels) -> torch.Tensor:
        """E_cont2D: sum over point pairs of |c - c^|^2, 224-px frame units.

        joints_viewer (B, 55, 3); to_pixels: callable viewer points (..., 3) -> original-image
        pixels (..., 2) (``RoughFit.to_pixels``), or (scale, (cx, cy)) meaning metres per pixel
        and the pixel of the viewer origin.
        """
        if joints_viewer.dim() == 2:
            joints_viewer = joints_viewer[None]
        if self.empty or not self.pairs_2d:
            return joints_viewer.sum() * 0.0
        kj = list(KEYPOINT_SMPLX_INDICES)
        if callable(to_pixels):
            px = to_pixels(joints_viewer[:, kj])
        else:
            s, (cx, cy) = to_pixels
            j = joints_viewer[:, kj]
            px = torch.stack([cx + j[..., 0] / s, cy - j[..., 1] / s], -1)
        px = px * self.frame_scale
        a, b, t, target = self._pairs_2d_tensors()
        p = torch.lerp(px[:, a], px[:, b], t.to(px.dtype))            # (B, 2, P, 2): both ends
        c = p[:, 1] - p[:, 0]
        return ((c - target.to(c.dtype)) ** 2).sum()

    def _pairs_2d_tensors(self):
        """``pairs_2d`` as index / weight tensors (rebuilt when the list changes): keypoint
        indices a, b (2, P) of each pair's two bones, their parameters t (2, P, 1) and the drawn
        vectors (P, 2)."""
        key = (id(self.pairs_2d), len(self.pairs_2d))
        if getattr(self, "_pairs_2d_key", None) != key:
            ends = [[SKETCH_BONE_INDICES[q[k]] for q in self.pairs_2d] for k in (0, 2)]
            self._pairs_2d_cache = (
                torch.tensor([[e[0] for e in side] for side in ends]),
                torch.tensor([[e[1] for e in side] for side in ends]),
                torch.tensor([[float(q[k]) for q in self.pairs_2d] for k in (1, 3)])[..., None],
                torch.stack([q[4] for q in self.pairs_2d]))
            self._pairs_2d_key = key
        return self._pairs_2d_cache

    def loss(self, vertices, joints_viewer, to_pixels) -> torch.Tensor:
        """lambda_3D E_cont3D + lambda_2D E_cont2D (the paper's E_contacts) + lambda_close
        times the regions' squared gaps (``SelfContactLoss.closing``)."""
        t3 = self.loss_3d_terms(vertices)
        e = self.lambda_3d * t3["total"] + self.lambda_2d * self.loss_2d(joints_viewer, to_pixels)
        if self.lambda_close > 0 and "closing" in t3:
            e = e + self.lambda_close * t3["closing"]
        return e

    def measure(self, vertices: torch.Tensor) -> list:
        """Fill in each kept region's two touching body parts and final 3D gap from the posed
        mesh (1, V, 3) or (1, Vc, 3); returns the regions."""
        if self.empty or self.self_contact is None:
            return self.regions
        v = self.contact_mesh_vertices(vertices)[0]
        for region, (gap, i, j) in zip(self.regions, self.self_contact.region_gaps(v)):
            region.gap_m = gap
            if self.part_of is not None:
                region.regions = [PART_NAMES[int(self.part_of[i])],
                                  PART_NAMES[int(self.part_of[j])]]
        return self.regions
