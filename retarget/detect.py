"""Bone maps: which target bone carries each SMPL-X joint.

``detect_bone_map(target_obj)`` tries every alias table in ``bone_maps/*.json`` (one per rig
family, plain data) against the armature's bone names, keeps the family that names the most
joints, and fills joints the names leave out from the armature's shape (chains from the hips
by side and length). An armature no table knows is mapped from its shape alone. Maps are saved
and loaded as plain JSON the user can edit.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from .bone_table import (FINGERS, SMPLX_INDEX, SMPLX_JOINT_NAMES, describe,
                         missing_required)

MAP_FORMAT = "retarget-bone-map/1"
TABLE_DIR = Path(__file__).resolve().parent / "bone_maps"
MIN_NAMED = 8  # a family must name at least this many joints to count as detected


@dataclass
class BoneMapResult:
    """A bone map: ``mapping`` {SMPL-X joint: target bone}, plus what it could not map."""
    family: str
    mapping: dict
    unmapped: list
    notes: list = field(default_factory=list)
    label: str = ""
    drive: str = ""            # which bones of a control rig are driven, e.g. "FK controls"
    root_pivot: list = field(default_factory=list)   # bones whose head is the hips pivot
    switches: list = field(default_factory=list)     # custom properties set before posing
    followers: dict = field(default_factory=dict)    # helper bone -> joint it stays glued to
    root_bone: list = field(default_factory=list)    # bones that carry root motion (first found)
    segments: dict = field(default_factory=dict)     # joint -> bones giving its rest direction

    @property
    def missing_required(self) -> list:
        return missing_required(self.mapping)

    def to_dict(self) -> dict:
        return {"format": MAP_FORMAT, "family": self.family, "label": self.label,
                "drive": self.drive, "root_pivot": list(self.root_pivot),
                "switches": list(self.switches), "followers": dict(self.followers),
                "root_bone": list(self.root_bone), "segments": dict(self.segments),
                "notes": list(self.notes),
                "mapping": {j: self.mapping[j] for j in SMPLX_JOINT_NAMES if j in self.mapping}}

    @classmethod
    def from_dict(cls, data: dict) -> "BoneMapResult":
        if "mapping" not in data or not isinstance(data["mapping"], dict):
            raise ValueError("a bone map needs a 'mapping' object {smplx_joint: target_bone}")
        unknown = [k for k in data["mapping"] if k not in SMPLX_INDEX]
        if unknown:
            raise ValueError("bone map names joints SMPL-X does not have: " + ", ".join(unknown)
                             + " (keys are SMPL-X joint names such as 'left_elbow')")
        mapping = {k: str(v) for k, v in data["mapping"].items() if v}
        used = {}
        for joint, bone in mapping.items():
            if bone in used:
                raise ValueError(f"bone map gives target bone '{bone}' to both "
                                 f"'{used[bone]}' and '{joint}'")
            used[bone] = joint
        return cls(family=data.get("family", "custom"), mapping=mapping,
                   unmapped=[j for j in SMPLX_JOINT_NAMES if j not in mapping],
                   notes=list(data.get("notes", [])), label=data.get("label", ""),
                   drive=data.get("drive", ""), root_pivot=list(data.get("root_pivot", [])),
                   switches=list(data.get("switches", [])),
                   followers=dict(data.get("followers", {})),
                   root_bone=_as_list(data.get("root_bone", [])),
                   segments={k: _as_list(v) for k, v in data.get("segments", {}).items()})

    def summary(self) -> str:
        head = f"{self.label or self.family}: {len(self.mapping)} of {len(SMPLX_JOINT_NAMES)} joints mapped"
        if self.drive:
            head += f", driving {self.drive}"
        return head


def _as_list(value):
    return [value] if isinstance(value, str) else list(value)


TABLE_FIELDS = ("drive", "root_pivot", "switches", "followers", "root_bone", "segments")


def apply_table(result: BoneMapResult, table: dict) -> BoneMapResult:
    """Copy a family table's rig-level settings (everything but the aliases) onto a map."""
    result.label = table.get("label", table["family"])
    result.drive = table.get("drive", "")
    result.root_pivot = _as_list(table.get("root_pivot", []))
    result.switches = list(table.get("switches", []))
    result.followers = dict(table.get("followers", {}))
    result.root_bone = _as_list(table.get("root_bone", []))
    result.segments = {k: _as_list(v) for k, v in table.get("segments", {}).items()}
    return result


def save_bone_map(bone_map, path) -> Path:
    """Write a map (a BoneMapResult or a plain {joint: bone} dict) as JSON; returns the path."""
    if isinstance(bone_map, dict):
        bone_map = BoneMapResult.from_dict({"mapping": bone_map})
    path = Path(path)
    path.write_text(json.dumps(bone_map.to_dict(), indent=2) + "\n", encoding="utf-8")
    return path


def load_bone_map(path) -> BoneMapResult:
    """Read a map written by save_bone_map (or by hand: only ``mapping`` is needed)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"bone map file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"bone map {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"bone map {path} must hold a JSON object")
    return BoneMapResult.from_dict(data)


@lru_cache(maxsize=1)
def family_tables() -> tuple:
    """The alias tables in bone_maps/, loaded once."""
    tables = []
    for path in sorted(TABLE_DIR.glob("*.json")):
        table = json.loads(path.read_text(encoding="utf-8"))
        table["_prefix"] = re.compile(table.get("prefix_pattern") or r"^$^")
        tables.append(table)
    return tuple(tables)


def _match_table(table, names) -> tuple:
    prefix = table["_prefix"]
    index = {}
    for name in names:
        index.setdefault(prefix.sub("", name).lower(), name)
    mapping, used = {}, set()
    for joint, aliases in table["bones"].items():
        for alias in aliases:
            bone = index.get(alias.lower())
            if bone is not None and bone not in used:
                mapping[joint] = bone
                used.add(bone)
                break
    name_set = set(names)
    markers = sum(1 for m in table.get("markers", ()) if m in name_set)
    return mapping, len(mapping) + 0.5 * markers


def detect_bone_map(target_obj) -> BoneMapResult:
    """Detect the map for an armature object from its bone names, then its shape."""
    if target_obj is None or getattr(target_obj, "type", None) != "ARMATURE":
        raise ValueError("detect_bone_map needs an armature object")
    names = [b.name for b in target_obj.data.bones]
    best = None
    for table in family_tables():
        mapping, score = _match_table(table, names)
        key = (score, table.get("tie_priority", 0))
        if best is None or key > best[0]:
            best = (key, table, mapping)
    (score, _), table, mapping = best
    notes = []
    if len(mapping) >= MIN_NAMED:
        result = apply_table(BoneMapResult(family=table["family"], mapping=dict(mapping),
                                           unmapped=[], notes=list(table.get("notes", []))),
                             table)
        if result.missing_required:
            shape, shape_notes = structural_map(target_obj, exclude=set(mapping.values()))
            filled = {j: b for j, b in shape.items() if j not in result.mapping}
            if filled:
                result.mapping.update(filled)
                notes.append("named from the armature's shape (bone names not recognised): "
                              + ", ".join(f"{j} -> {b}" for j, b in filled.items()))
    else:
        shape, notes = structural_map(target_obj)
        result = BoneMapResult(family="structural", mapping=shape, unmapped=[],
                               label="Unknown rig (mapped from its shape)",
                               notes=["no known rig family matched the bone names; joints "
                                      "were guessed from chains from the hips by side and length"])
    result.notes.extend(notes)
    result.unmapped = [j for j in SMPLX_JOINT_NAMES if j not in result.mapping]
    missing = result.missing_required
    if missing:
        result.notes.append("cannot retarget yet, no bone found for: "
                            + "; ".join(describe(m.split(" or ")[0]) if " or " not in m
                                        else m for m in missing))
    return result


# --------------------------------------------------------------------------------------------
# Structural guess: chains from the hips by side and length.

def structural_map(obj, exclude=()) -> tuple:
    """Guess joints from the rest shape of ``obj`` (world space, Z up); ignores ``exclude``."""
    mw = obj.matrix_world
    bones = [b for b in obj.data.bones if b.name not in exclude]
    notes = []
    if len(bones) < 10:
        return {}, [f"only {len(bones)} bones: too few for a humanoid"]
    by_name = {b.name: b for b in bones}
    parent = {b.name: (b.parent.name if b.parent is not None and b.parent.name in by_name else None)
              for b in bones}
    children = {b.name: [] for b in bones}
    for n, p in parent.items():
        if p is not None:
            children[p].append(n)
    head = {b.name: mw @ b.head_local for b in bones}
    tail = {b.name: mw @ b.tail_local for b in bones}
    zs = [v.z for v in head.values()] + [v.z for v in tail.values()]
    floor, top = min(zs), max(zs)
    height = top - floor
    if height <= 0:
        return {}, ["the armature has no height"]
    cx = sorted(v.x for v in head.values())[len(head) // 2]

    def path_to_root(name):
        out = []
        while name is not None:
            out.append(name)
            name = parent[name]
        return out[::-1]

    def low(n):
        return min(head[n].z, tail[n].z)

    leaves = [n for n in by_name if not children[n]]
    feet = sorted((n for n in leaves if low(n) < floor + 0.25 * height), key=low)
    foot_a = next((n for n in feet), None)
    foot_b = None
    if foot_a is not None:
        side_a = tail[foot_a].x - cx
        foot_b = next((n for n in feet if (tail[n].x - cx) * side_a < 0), None)
    if foot_a is None or foot_b is None:
        return {}, ["no pair of legs reaching the floor on both sides"]
    pa, pb = path_to_root(foot_a), path_to_root(foot_b)
    common = [a for a, b in zip(pa, pb) if a == b]
    if not common:
        return {}, ["the two legs do not meet at a common hips bone"]
    hips = common[-1]
    leg_chains = [pa[len(common):], pb[len(common):]]

    # Facing: the toes lie in front of the hips (heads only: imported bones' tails are
    # arbitrary). Blender characters usually face -Y. Character's left = up x forward.
    fy = sum(head[c[-1]].y - head[c[0]].y for c in leg_chains)
    forward_sign = 1.0 if fy > 0.03 * height else -1.0
    left_sign = -forward_sign                       # up x (0, s, 0) = (-s, 0, 0)

    # The hips: the lowest common bone of both legs whose subtree also holds the upper body.
    def subtree(n):
        out, stack = set(), [n]
        while stack:
            m = stack.pop()
            out.add(m)
            stack.extend(children[m])
        return out

    def has_upper(n):
        return any(m not in set(leg_chains[0]) | set(leg_chains[1]) and not children[m]
                   and head[m].z > floor + 0.6 * height for m in subtree(n))
    while not has_upper(hips) and parent[hips] is not None:
        leg_chains = [[hips] + c for c in leg_chains]
        hips = parent[hips]

    below = set(n for c in leg_chains for n in c)
    hip_sub = subtree(hips)
    upper_leaves = [n for n in leaves if n in hip_sub and n not in below
                    and head[n].z > floor + 0.4 * height]
    if not upper_leaves:
        return {}, ["nothing above the hips: no spine, arms or head"]

    def side_of(n):
        return (tail[n].x - cx) * left_sign

    hand_l = max(upper_leaves, key=side_of)
    hand_r = min(upper_leaves, key=side_of)
    mapping = {"pelvis": hips}
    if side_of(hand_l) < 0.15 * height or -side_of(hand_r) < 0.15 * height:
        return mapping, ["no arms reaching out to both sides"]
    ph, pr = path_to_root(hand_l), path_to_root(hand_r)
    common_arm = [a for a, b in zip(ph, pr) if a == b]
    chest = common_arm[-1]
    if hips not in common_arm or chest == hips:
        spine = []
    else:
        spine = common_arm[common_arm.index(hips) + 1:]
    if spine:
        mapping["spine3"] = spine[-1]
        lower = spine[:-1]
        rise = head[spine[-1]].z - head[hips].z
        if lower and rise > 0:
            def frac(n):
                return (head[n].z - head[hips].z) / rise
            s1 = min(lower, key=lambda n: abs(frac(n) - 0.37))
            mapping["spine1"] = s1
            upper = [n for n in lower[lower.index(s1) + 1:]]
            if upper:
                mapping["spine2"] = min(upper, key=lambda n: abs(frac(n) - 0.8))
    arm_sets = set(ph[len(common_arm):]) | set(pr[len(common_arm):])
    head_leaves = [n for n in upper_leaves if n not in arm_sets and chest in path_to_root(n)
                   and n != chest]
    if head_leaves:
        top_leaf = max(head_leaves, key=lambda n: head[n].z)
        pt = path_to_root(top_leaf)
        neck_chain = pt[pt.index(chest) + 1:]
        branching = [n for n in neck_chain[:-1] if len(children[n]) >= 2]
        if branching:                          # eyes, jaw, hair, face hang from the head
            head_bone = branching[-1]
        else:                                  # by proportion: the skull's base
            leg = max(head[hips].z - floor, 1e-6)
            base = head[chest].z
            head_bone = min(neck_chain, key=lambda n: abs(head[n].z - base - 0.38 * leg))
        mapping["head"] = head_bone
        before = neck_chain[:neck_chain.index(head_bone)]
        if before:
            mapping["neck"] = before[0]

    def deepest_at(chain, i):
        """Of bones starting where chain[i] starts (helper parents), the last one."""
        while i + 1 < len(chain) and (head[chain[i + 1]] - head[chain[i]]).length < 1e-3 * height:
            i += 1
        return i

    def chain_points(chain):
        pts = [head[n] for n in chain] + [tail[chain[-1]]]
        return pts

    # Legs.
    for chain in leg_chains:
        side = "left" if side_of(chain[-1]) > 0 else "right"
        pts = chain_points(chain)
        thigh = None
        for i in range(len(chain)):
            seg = pts[i + 1] - pts[i]
            if seg.length > 0.05 * height and seg.normalized().z < -0.85:
                thigh = i
                break
        if thigh is None:
            notes.append(f"{side} leg: no bone going down from the hips")
            continue
        ankle = next((i for i in range(thigh + 1, len(chain))
                      if head[chain[i]].z < floor + 0.13 * height), None)
        if ankle is None or ankle - thigh < 2:
            notes.append(f"{side} leg: could not find knee and ankle")
            continue
        mid = (head[chain[thigh]].z + head[chain[ankle]].z) / 2
        knee = min(range(thigh + 1, ankle), key=lambda i: abs(head[chain[i]].z - mid))
        thigh = deepest_at(chain, thigh)
        mapping[f"{side}_hip"] = chain[thigh]
        mapping[f"{side}_knee"] = chain[knee]
        mapping[f"{side}_ankle"] = chain[ankle]
        if ankle + 1 < len(chain):
            mapping[f"{side}_foot"] = chain[ankle + 1]

    # Arms and fingers.
    for hand_leaf, path in ((hand_l, ph), (hand_r, pr)):
        side = "left" if hand_leaf == hand_l else "right"
        chain = path[len(common_arm):]
        # the hand: where two or more finger chains (two bones or more) branch off
        branching = [i for i, n in enumerate(chain)
                     if sum(1 for c in children[n] if children[c]) >= 2]
        wrist = branching[-1] if branching else len(chain) - 1
        if wrist < 2:
            notes.append(f"{side} arm: too few bones between chest and hand")
            continue
        arc = [0.0]
        for i in range(1, wrist + 1):
            arc.append(arc[-1] + (head[chain[i]] - head[chain[i - 1]]).length)
        total = arc[wrist]
        start = 0
        if wrist >= 3 and arc[1] < 0.3 * total:
            mapping[f"{side}_collar"] = chain[0]
            start = min(range(1, wrist - 1), key=lambda i: abs(arc[i] - 0.22 * total))
        shoulder_arc = arc[start]
        mid = (shoulder_arc + total) / 2
        if wrist - start < 2:
            notes.append(f"{side} arm: could not find the elbow")
            continue
        start = deepest_at(chain, start)
        if wrist - start < 2:
            notes.append(f"{side} arm: could not find the elbow")
            continue
        elbow = min(range(start + 1, wrist), key=lambda i: abs(arc[i] - mid))
        mapping[f"{side}_shoulder"] = chain[start]
        mapping[f"{side}_elbow"] = chain[elbow]
        mapping[f"{side}_wrist"] = chain[wrist]
        _map_fingers(chain[wrist], side, children, head, tail, forward_sign, mapping)
    return mapping, notes


def _map_fingers(hand, side, children, head, tail, forward_sign, mapping):
    fingers = []
    for child in children[hand]:
        chain = [child]
        while children[chain[-1]]:
            chain.append(max(children[chain[-1]], key=lambda n: len(children[n])))
        lengths = [(tail[n] - head[n]).length for n in chain]
        if len(chain) >= 4 and lengths[-1] < 0.6 * lengths[-2]:
            chain, lengths = chain[:-1], lengths[:-1]
        if len(chain) < 3:
            continue
        fingers.append(chain[-3:])
    if len(fingers) < 2:
        return
    wrist = head[hand]
    thumb = min(fingers, key=lambda c: (head[c[0]] - wrist).length)
    rest = sorted((c for c in fingers if c is not thumb),
                  key=lambda c: -forward_sign * head[c[0]].y)   # most forward first
    names = {"thumb": thumb}
    order = ("index", "middle", "ring", "pinky")
    if len(rest) == 3:
        order = ("index", "middle", "pinky")
    for finger, chain in zip(order, rest):
        names[finger] = chain
    for finger, chain in names.items():
        if finger in FINGERS:
            for k, bone in enumerate(chain, 1):
                mapping[f"{side}_{finger}{k}"] = bone


__all__ = ["BoneMapResult", "detect_bone_map", "load_bone_map", "save_bone_map",
           "structural_map", "family_tables"]
