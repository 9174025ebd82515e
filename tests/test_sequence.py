"""A sequence of drawings: the neighbours settle the unsure readings (core.sequence, no bpy)."""
import json
from pathlib import Path

import numpy as np
import pytest

from sketch2pose_addon.core import corrections, pipeline, readings, sequence
from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
from sketch2pose_addon.core.result import PoseResult

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "sequence"


def _joints(go, bp):
    import torch
    body = pipeline.get_body()
    with torch.no_grad():
        _, j = body.forward(torch.tensor(np.asarray(go, np.float32))[None],
                            torch.tensor(np.asarray(bp, np.float32))[None], return_verts=False)
    return j[0].numpy().astype(float)


def _result(go, bp, facing=None):
    smplx = {"global_orient": np.asarray(go, np.float32), "body_pose": np.asarray(bp, np.float32)}
    extras = {"facing": facing} if facing else {}
    kp = np.ones((18, 3))                  # every joint drawn
    return PoseResult("", (100, 100), kp, smplx, _joints(go, bp), extras=extras)


def _walk(n):
    """n poses of a slow arm raise, the left forearm pointing toward the viewer."""
    out = []
    for i in range(n):
        bp = np.zeros(63)
        bp[(16 - 1) * 3 + 2] = -0.6 - 0.05 * i          # left shoulder: arm down a little
        bp[(18 - 1) * 3 + 1] = -1.0                     # left elbow bent toward the viewer
        go = np.array([0.0, 0.1 * i, 0.0])
        out.append((go, bp))
    return out


def test_neighbours_pick_the_reading_nearest_them_and_keep_sure_drawings():
    body = pipeline.get_body()
    poses = _walk(5)
    own = [_result(go, bp) for go, bp in poses]
    assert all(corrections.depth_of(r.joints_3d, "left_wrist") == "toward" for r in own)
    # drawing 2 alone read its forearm away; its alternative is the true (toward) reading
    go, bp = corrections.flip_bone(body, *poses[2], "left_wrist")
    wrong = _result(go, bp)
    assert corrections.depth_of(wrong.joints_3d, "left_wrist") == "away"
    cands = [[sequence.Reading(r)] for r in own]
    cands[2] = [sequence.Reading(wrong), sequence.Reading(own[2], "depth", ("left_wrist",))]
    pick = sequence.choose(cands)
    assert pick == [0, 0, 1, 0, 0]
    # a sure drawing (one reading) keeps it whatever its neighbours do
    cands = [[sequence.Reading(r)] for r in own]
    cands[2] = [sequence.Reading(wrong)]
    assert sequence.choose(cands) == [0] * 5
    # the alternative pays its cost: farther from the neighbours than the own reading, or
    # nearer by less than the cost, it is not taken
    cands = [[sequence.Reading(r)] for r in own]
    cands[2] = [sequence.Reading(own[2]), sequence.Reading(wrong, "depth", ("left_wrist",))]
    assert sequence.choose(cands) == [0] * 5
    d_own = sequence.pose_distance(own[1].joints_3d, own[2].joints_3d)
    d_alt = sequence.pose_distance(own[1].joints_3d, wrong.joints_3d)
    assert d_alt > d_own + 5
    cands[2] = [sequence.Reading(wrong), sequence.Reading(own[2], "depth", ("left_wrist",))]
    assert sequence.choose(cands, alternative_cost=4 * (d_alt - d_own))[2] == 0


def test_a_facing_flip_between_neighbours_is_settled_and_a_shown_turn_is_kept():
    poses = _walk(4)
    own = [_result(go, bp) for go, bp in poses]
    mirrored = [_result(*readings.mirror_pose(go, bp)) for go, bp in poses]
    assert corrections.facing_of(mirrored[1].joints_3d)[0] == "away"
    assert sequence.facing_flips([r.joints_3d for r in own]) == 0
    assert sequence.facing_flips([own[0].joints_3d, mirrored[1].joints_3d,
                                  own[2].joints_3d]) == 2
    # drawing 1 alone faced away, unsure: the neighbours turn it back
    cands = [[sequence.Reading(r)] for r in own]
    cands[1] = [sequence.Reading(mirrored[1]), sequence.Reading(own[1], "facing")]
    assert sequence.choose(cands) == [0, 1, 0, 0]
    # the drawings turn (sure facings from drawing 2 on): the turn stays
    cands = [[sequence.Reading(own[0])], [sequence.Reading(own[1])],
             [sequence.Reading(mirrored[2])], [sequence.Reading(mirrored[3])]]
    assert sequence.choose(cands) == [0, 0, 0, 0]
    # an unsure drawing next to the turn follows the nearer side
    cands[3] = [sequence.Reading(own[3]), sequence.Reading(mirrored[3], "facing")]
    assert sequence.choose(cands)[3] == 1


def test_settle_alone_keeps_every_pose_and_records_the_reading():
    own = [_result(go, bp) for go, bp in _walk(3)]
    out = sequence.settle(own, neighbours=False)
    assert [r.extras["sequence"] for r in out] == [
        {"index": i, "reading": "own", "readings": 1, "flipped": []} for i in range(3)]
    for a, b in zip(own, out):
        assert a is not b and "sequence" not in a.extras
        np.testing.assert_array_equal(a.joints_3d, b.joints_3d)


def test_key_frames_and_continuous_quaternions():
    assert sequence.key_frames(4, 1, 4) == [1, 5, 9, 13]
    assert sequence.key_frames(2, 10, 1) == [10, 11]
    with pytest.raises(ValueError):
        sequence.key_frames(3, 1, 0)
    q = np.array([[1.0, 0, 0, 0], [-0.99, -0.1, 0, 0], [0.98, 0.2, 0, 0]])
    out = sequence.continuous_quaternions(q)
    assert (out[1] @ out[0]) > 0 and (out[2] @ out[1]) > 0
    np.testing.assert_allclose(np.abs(out), np.abs(q))


def test_an_unsure_drawing_lists_its_mirrored_facing_and_depth_alternatives():
    """A drawing of the held-out test sequence from its true joints, with the network's
    facing taken as unsure (60 %): its readings are its own, the mirrored facing and the
    depth alternatives Next Solution lists, within DEPTH_CLOSE of its own energy."""
    truth = json.loads((DATA / "truth.json").read_text())
    d = truth["drawings"][2]
    kp = np.zeros((18, 3))
    for i, n in enumerate(KEYPOINT_NAMES):
        if n in d["keypoints"]:
            kp[i] = d["keypoints"][n]
    options = pipeline.FitOptions(facing="auto", facing_prob=0.6)
    res = pipeline.pose_from_keypoints(kp, (400, 400), options)
    assert res.extras["facing"]["unsure"] is True
    rs = sequence.readings(res, options)
    assert rs[0].result is res and rs[0].kind == "own"
    assert rs[1].kind == "facing"
    assert (corrections.facing_of(rs[1].result.joints_3d)[0]
            != corrections.facing_of(res.joints_3d)[0])
    depth = [r for r in rs if r.kind == "depth"]
    for r in depth:
        assert r.energy <= rs[0].energy + sequence.DEPTH_CLOSE
        assert r.flipped and corrections.depth_reading(r.result) != corrections.depth_reading(res)


def test_a_limb_flipped_against_both_neighbours_is_proposed_for_flipping():
    body = pipeline.get_body()
    poses = _walk(5)
    own = [_result(go, bp) for go, bp in poses]
    go, bp = corrections.flip_bone(body, *poses[2], "left_wrist")
    seq = own[:2] + [_result(go, bp)] + own[3:]
    assert sequence.neighbour_flips(seq, 2) == ["left_wrist"]
    # its neighbours each have one neighbour that disagrees and one that agrees: not them
    assert "left_wrist" not in sequence.neighbour_flips(seq, 1)
    assert "left_wrist" not in sequence.neighbour_flips(seq, 3)
    # at the end of the sequence the one neighbour decides
    seq = own[:4] + [seq[2]]
    assert sequence.neighbour_flips(seq, 4) == ["left_wrist"]
    # a joint not drawn is no reading of the drawing
    seq[4].keypoints[KEYPOINT_NAMES.index("left_wrist"), 2] = 0
    assert sequence.neighbour_flips(seq, 4) == []
