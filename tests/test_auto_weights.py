"""Automatic weights: the inside test against an analytic box, stub bones, the
bones= restriction of select_handles, and LBS with automatic weights against LBS
with the artist weights of the shared glTF files."""

import warnings

import numpy as np
import pytest
from conftest import SHARED_DATA, load_shared, random_forest

from warpskin import Mesh, Skeleton, auto_weights, select_handles
from warpskin.automatic_weights import NEIGHBOUR_BLEND, auto_handles, blend_with_neighbours, surface_aware_handles
from warpskin.bone_regions import (
    BEND_MIN_DEGREES,
    BRANCH_REACH,
    CO_HEADED_RADII,
    JOINT_REACH,
    co_headed_groups,
    extend_stub_bones,
    free_between_siblings,
    inside_segments,
    joint_aware_distances,
    joint_vertices,
    merge_co_headed,
)
from warpskin.handles import handles_by_distance, jaccard_per_bone, segment_distances


def box_mesh(lo, hi):
    """A closed axis-aligned box, 8 vertices and 12 outward triangles."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    F = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    return Mesh(V, F)


def test_inside_segments_clip_to_an_analytic_box(rng):
    """Random segments clipped to the unit box: the clipped ends are the first and
    last of the 33 samples inside the box by the analytic test (|x_i| < 1)."""
    import igl  # noqa: F401 (the inside test needs libigl)

    box = box_mesh([-1, -1, -1], [1, 1, 1])
    H, T = rng.uniform(-2, 2, size=(40, 3)), rng.uniform(-2, 2, size=(40, 3))
    h, t, any_inside, head_inside = inside_segments(box, H, T)
    s = np.linspace(0, 1, 33)
    for k in range(len(H)):
        samples = H[k] + s[:, None] * (T[k] - H[k])
        inside = np.all(np.abs(samples) < 1, axis=1)
        assert any_inside[k] == inside.any()
        assert head_inside[k] == inside[0]
        if inside.any():
            idx = np.flatnonzero(inside)
            np.testing.assert_allclose(h[k], samples[idx[0]], atol=1e-12)
            np.testing.assert_allclose(t[k], samples[idx[-1]], atol=1e-12)


def test_stub_leaf_bones_extend_along_their_parent():
    """A leaf of 1% of its parent's length reaches on by the parent's length; a long
    leaf and inner bones keep their tails."""
    heads = np.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [1, 0, 0]], float)
    tails = np.array([[0, 1, 0], [0, 2, 0], [0, 2.01, 0], [2, 0, 0]], float)
    skel = Skeleton(heads, tails, np.array([-1, 0, 1, 0]))
    out = extend_stub_bones(skel)
    np.testing.assert_allclose(out[2], [0, 3, 0])  # parent 1 runs (0,1,0) -> (0,2,0), length 1
    np.testing.assert_allclose(out[[0, 1, 3]], tails[[0, 1, 3]])


def joint_rule_by_loops(dist, param, skeleton):
    """joint_aware_distances written point by point from its docstring's rules."""
    n, K = dist.shape
    parents = skeleton.parents

    def angle(a, b):
        u, v = skeleton.tails[a] - skeleton.heads[a], skeleton.tails[b] - skeleton.heads[b]
        return np.degrees(np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1)))

    children = [[c for c in range(K) if parents[c] == b] for b in range(K)]
    out = np.empty_like(dist)
    for i in range(n):
        for b in range(K):
            p = parents[b]
            if p >= 0 and len(children[p]) >= 2 and param[i, b] <= BRANCH_REACH:
                out[i, b] = np.inf  # near its own start at a branching joint: the parent's
            elif (
                len(children[b]) == 1
                and angle(b, children[b][0]) >= BEND_MIN_DEGREES
                and param[i, children[b][0]] <= 0
                and param[i, b] >= 1
            ):
                out[i, b] = np.inf  # past its tail and behind its only child's head at a bent joint: the child's
            else:
                credit = [dist[i, c] for c in children[b] if len(children[b]) >= 2 and param[i, c] <= BRANCH_REACH]
                out[i, b] = min([dist[i, b]] + credit)
    return out


def test_joint_aware_distances_against_loops(rng):
    """Random forests (parents in shuffled order, nested branching joints) and points."""
    for _ in range(5):
        skel = random_forest(rng, 9, num_roots=2)
        P = rng.normal(size=(300, 3))
        dist, param = segment_distances(P, skel.heads, skel.tails, with_parameter=True)
        np.testing.assert_array_equal(joint_aware_distances(dist, param, skel), joint_rule_by_loops(dist, param, skel))


def connected_forest(rng, num_bones, num_roots=2):
    """A random forest whose children start at their parent's tail (joints), parents in
    shuffled order."""
    skel = random_forest(rng, num_bones, num_roots=num_roots)
    heads, tails, P = skel.heads.copy(), skel.tails.copy(), skel.parents
    for k in np.argsort(skel.depths(), kind="stable"):  # parents before children
        if P[k] >= 0:
            heads[k] = tails[P[k]]
            tails[k] = heads[k] + rng.normal(size=3)
    return Skeleton(heads, tails, P)


def test_joint_vertices_against_a_loop(rng):
    """joint_vertices against its docstring read point by point: points scattered around
    the joints of random connected forests, some of them already handles."""
    found = 0
    for _ in range(5):
        skel = connected_forest(rng, 8)
        joints = skel.heads[skel.parents >= 0]
        P = np.concatenate(
            [joints[rng.integers(0, len(joints), 600)] + 0.03 * rng.normal(size=(600, 3)), rng.normal(size=(100, 3))]
        )
        dist, param = segment_distances(P, skel.heads, skel.tails, with_parameter=True)
        handles = np.where(rng.random(len(P)) < 0.3, rng.integers(0, 8, len(P)), -1)
        expected = []
        for i in range(len(P)):
            a, b = np.argsort(dist[i])[:2]
            if handles[i] >= 0:
                continue
            for parent, child in ((a, b), (b, a)):
                leaf = not np.any(skel.parents == child)
                if (
                    skel.parents[child] == parent
                    and not leaf
                    and param[i, child] <= JOINT_REACH
                    and param[i, parent] >= 1 - JOINT_REACH
                ):
                    expected.append((i, parent, child))
        got = joint_vertices(handles, dist, param, skel)
        found += len(expected)
        assert list(zip(got.vertices.tolist(), got.parents.tolist(), got.children.tolist())) == [
            (int(i), int(p), int(c)) for i, p, c in expected
        ]
    assert found > 0  # the rule was exercised


def clamped_cotangent_average(V, F, W):
    """(n, K) each row of W replaced by the average of its neighbours' rows, an edge
    weighing 1/2 cot of each corner facing it, clamped at 0; computed face by face with
    angles from arccos (rows without such a neighbour: unchanged)."""
    n = len(V)
    A = np.zeros((n, n))
    for face in F:
        for c in range(3):
            o, a, b = face[c], face[(c + 1) % 3], face[(c + 2) % 3]
            u, v = V[a] - V[o], V[b] - V[o]
            angle = np.arccos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)), -1, 1))
            w = max(0.5 / np.tan(angle), 0.0) if 0 < angle < np.pi else 0.0
            A[a, b] += w
            A[b, a] += w
    total = A.sum(axis=1)
    out = W.copy()
    out[total > 0] = (A @ W)[total > 0] / total[total > 0, None]
    return out


def test_blend_with_neighbours_against_a_dense_loop(rng):
    """Random bumpy sphere (obtuse corners included) and random weights, some rows alike:
    (1 - s) W + s * (clamped-cotangent neighbour average) by a dense loop, for several s;
    rows stay in [0, 1] and keep their sums; bad shares and shapes are refused."""
    import warpskin as ws

    V, F = ws.mesh.upsample(box_mesh([-1, -1, -1], [1, 1, 1]).vertices, box_mesh([-1, -1, -1], [1, 1, 1]).faces, 300)
    V = V + rng.normal(scale=0.15, size=V.shape)
    mesh = Mesh(V, F)
    K = 5
    W = rng.dirichlet(np.ones(K), size=len(V))
    alike = rng.random(len(V)) < 0.6  # patches of identical one-hot rows: vertices that need not move
    W[alike] = np.eye(K)[0]
    average = clamped_cotangent_average(V, F, W)
    assert np.any(np.abs(average - W).max(axis=1) > 0.1)  # the average moves rows
    for share in (0.0, 0.3, NEIGHBOUR_BLEND, 1.0):
        got = blend_with_neighbours(mesh, W, share=share)
        np.testing.assert_allclose(got, (1 - share) * W + share * average, atol=1e-12)
        assert got.min() >= 0 and got.max() <= 1 + 1e-12
        np.testing.assert_allclose(got.sum(axis=1), 1, atol=1e-12)
    with pytest.raises(ValueError, match="share must lie in"):
        blend_with_neighbours(mesh, W, share=1.5)
    with pytest.raises(ValueError, match="expected"):
        blend_with_neighbours(mesh, W[:-1])


def test_blend_with_neighbours_on_fox_against_a_dense_loop():
    """Fox's welded surface (coarse, with obtuse corners) and its harmonic weights: the
    default auto_weights equals the dense loop's blend of auto_weights(blend=0)."""
    import warpskin as ws
    from warpskin.character import load_gltf_character

    path = SHARED_DATA / "gltf" / "Fox.glb"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    c = load_gltf_character(path)
    welded, vertex_map, representatives = ws.mesh.weld(c.mesh)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        harmonic = auto_weights(c.mesh, c.skeleton, blend=0)[representatives]
        blended = auto_weights(c.mesh, c.skeleton)
    average = clamped_cotangent_average(welded.vertices, welded.faces, harmonic)
    expected = (1 - NEIGHBOUR_BLEND) * harmonic + NEIGHBOUR_BLEND * average
    np.testing.assert_allclose(blended, expected[vertex_map], atol=1e-12)
    assert np.abs(blended - harmonic[vertex_map]).max() > 0.1  # the blend moved weights


def test_auto_weights_hold_joint_vertices_at_half_of_each_bone():
    """An L-shaped tube of an arm, a forearm and a hand: the free vertices at the elbow
    are held at exactly 1/2 and 1/2 by the harmonic solve (blend=0); every weight stays in
    [0, 1] and rows sum to 1; the default adds step 4's blend (a dense loop) to those weights."""
    import warpskin as ws

    arm = box_mesh([-0.3, -0.3, -0.3], [2.0, 0.3, 0.3])
    fore = box_mesh([1.4, -0.3, -0.3], [2.0, 2.9, 0.3])
    V = np.vstack([arm.vertices, fore.vertices])
    F = np.vstack([arm.faces, fore.faces + len(arm.vertices)])
    V, F = ws.mesh.upsample(V, F, 3000)
    mesh = Mesh(V, F)
    # a hand (2) at the end of the forearm (1): the elbow's child is no leaf
    skel = Skeleton(
        np.array([[0, 0, 0], [1.7, 0, 0], [1.7, 2.0, 0]], float),
        np.array([[1.7, 0, 0], [1.7, 2.0, 0], [1.7, 2.6, 0]], float),
        np.array([-1, 0, 1]),
    )
    W = auto_weights(mesh, skel, blend=0)
    # the blend acts on the welded surface (the two tubes share vertices where they meet)
    welded, vertex_map, representatives = ws.mesh.weld(mesh)
    harmonic = W[representatives]
    blended = (1 - NEIGHBOUR_BLEND) * harmonic + NEIGHBOUR_BLEND * clamped_cotangent_average(
        welded.vertices, welded.faces, harmonic
    )
    np.testing.assert_allclose(auto_weights(mesh, skel), blended[vertex_map], atol=1e-12)
    # every bone lies wholly inside the tubes (none is a stub), so the joint rule reads the plain distances
    dist, param = segment_distances(mesh.vertices, skel.heads, skel.tails, with_parameter=True)
    joints = joint_vertices(auto_handles(mesh, skel), dist, param, skel)
    assert joints.vertices.size > 0 and set(zip(joints.parents.tolist(), joints.children.tolist())) == {(0, 1)}
    np.testing.assert_allclose(W[joints.vertices, 0], 0.5, atol=1e-12)
    np.testing.assert_allclose(W[joints.vertices, 1], 0.5, atol=1e-12)
    assert W.min() >= -1e-12 and W.max() <= 1 + 1e-12
    np.testing.assert_allclose(W.sum(axis=1), 1, atol=1e-9)


def y_skeleton():
    """A pelvis bone at the origin (0), a spine up (1) and two legs down (2, 3), and a
    shin (4) bent forward at the end of leg 2."""
    heads = np.array([[0, 0, 0], [0, 0.1, 0], [-1, -0.1, 0], [1, -0.1, 0], [-1, -3, 0]], float)
    tails = np.array([[0, 0.1, 0], [0, 3, 0], [-1, -3, 0], [1, -3, 0], [-1, -3, 3]], float)
    return Skeleton(heads, tails, np.array([-1, 0, 0, 0, 2]))


def test_joint_rules_give_the_pelvis_to_the_parent_and_the_bend_to_the_child():
    skel = y_skeleton()
    points = np.array(
        [
            [-1.0, 0.4, 0.8],  # beside the hip joint, above the leg's head: the pelvis
            [-1.0, -1.5, 0.8],  # along leg 2
            [-1.0, -3.6, -0.3],  # below and behind the knee, past the leg's tail: the shin's
            [-1.0, -3.0, 1.5],
        ]
    )  # along the shin
    dist, param = segment_distances(points, skel.heads, skel.tails, with_parameter=True)
    plain = dist.argmin(axis=1)
    aware = joint_aware_distances(dist, param, skel).argmin(axis=1)
    assert plain[0] == 2 and aware[0] == 0
    assert np.isclose(dist[2, 2], dist[2, 4]) and aware[2] == 4  # plain distances tie at the knee
    assert plain[1] == aware[1] == 2 and plain[3] == aware[3] == 4


def test_siblings_leave_the_vertex_between_them_free():
    skel = y_skeleton()
    points = np.array([[0.02, -2.0, 0.0], [-0.9, -2.0, 0.0], [0.0, 2.0, 0.5]])
    dist = segment_distances(points, skel.heads, skel.tails)
    handles = np.array([3, 2, 1])
    # point 0 is between the legs (ratio 1.04 < 1.1), point 1 on leg 2, point 2 on the spine
    np.testing.assert_array_equal(free_between_siblings(handles, dist, skel.parents), [-1, 2, 1])
    np.testing.assert_array_equal(free_between_siblings(handles, dist, skel.parents, margin=1.01), [3, 2, 1])


def test_unlimited_bones_reach_every_vertex_nearest_them():
    """Two collinear bones; vertices far beyond the leaf's tail join it only when unlimited."""
    heads, tails = np.array([[0, 0, 0], [1, 0, 0]], float), np.array([[1, 0, 0], [2, 0, 0]], float)
    x = np.linspace(0.1, 1.9, 19)
    near = np.stack([x, np.full_like(x, 0.1), np.zeros_like(x)], axis=1)
    far = np.array([[4.0, 0.5, 0.0], [5.0, 0.0, 0.3]])
    dist, param = segment_distances(np.vstack([near, far]), heads, tails, with_parameter=True)
    limited = handles_by_distance(dist, param, factor=2.0, margin=1.05)
    unlimited = handles_by_distance(dist, param, factor=2.0, margin=1.05, unlimited=[False, True])
    assert np.all(limited[-2:] == -1) and np.all(unlimited[-2:] == 1)
    np.testing.assert_array_equal(limited[:-2], unlimited[:-2])


def test_a_root_outside_the_mesh_hands_its_vertices_to_its_child():
    """A glTF-style root from the floor up into a box, one child inside: the root gets
    no handle and no weight, the child takes the box's lower half."""
    box = box_mesh([-0.5, 0, -0.5], [0.5, 2, 0.5])
    V, F = box.vertices, box.faces
    # subdivide so the box has vertices along its height
    import warpskin as ws

    V, F = ws.mesh.upsample(V, F, 2000)
    mesh = Mesh(V, F)
    skel = Skeleton(
        np.array([[0, -1, 0], [0, 0.6, 0], [0, 1.3, 0]], float),
        np.array([[0, 0.6, 0], [0, 1.3, 0], [0, 1.9, 0]], float),
        np.array([-1, 0, 1]),
    )
    h = surface_aware_handles(mesh, skel)
    assert not np.any(h == 0) and np.any(h == 1) and np.any(h == 2)
    low = V[:, 1] < 0.3
    assert np.all(h[low & (h >= 0)] == 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the root's zero column is by design: no warning
        W = auto_weights(mesh, skel)
    assert np.all(W[:, 0] == 0)
    np.testing.assert_allclose(W.sum(axis=1), 1, atol=1e-9)


def test_select_handles_ignores_bones_left_out():
    c = load_shared("hand")
    K = c.skeleton.num_bones
    keep = np.arange(0, K, 2)
    h = select_handles(c.mesh, c.skeleton, bones=keep)
    assert set(np.unique(h[h >= 0])) <= set(keep)
    assert np.sum(h >= 0) > 0  # the kept bones still take handles
    with pytest.raises(ValueError, match="bones must be"):
        select_handles(c.mesh, c.skeleton, bones=[K])


@pytest.mark.parametrize("name", ["hand", "context-aware", "cylinder"])
def test_auto_weights_course_characters(name):
    """In [0, 1] to 1e-9, rows summing to 1, and handles closer to the reference
    handles than select_handles' (measured: hand 0.564 -> 0.649, context-aware 0.254 -> 0.601)."""
    c = load_shared(name)
    K = c.skeleton.num_bones
    W = auto_weights(c.mesh, c.skeleton)
    assert W.shape == (c.mesh.num_vertices, K)
    assert W.min() >= -1e-9 and W.max() <= 1 + 1e-9
    np.testing.assert_allclose(W.sum(axis=1), 1, atol=1e-9)
    ours = np.nanmean(jaccard_per_bone(auto_handles(c.mesh, c.skeleton), c.handles, K))
    today = np.nanmean(jaccard_per_bone(select_handles(c.mesh, c.skeleton), c.handles, K))
    assert ours >= today - 0.01  # cylinder: 0.995 vs 0.996
    if name in ("hand", "context-aware"):
        assert ours >= 0.6  # the target (measured 0.649 and 0.601)


def test_co_headed_groups_against_a_loop(rng):
    """Bones sharing a head join a group only when each is no longer than CO_HEADED_RADII
    times the head's distance to the surface; checked against a pairwise loop."""
    V = rng.normal(size=(300, 3))
    V *= 2.0 / np.linalg.norm(V, axis=1, keepdims=True)  # a sphere of radius 2 about the origin
    found = rejected = 0
    for _ in range(20):
        K = 7
        centres = np.array([[0.0, 0, 0], [0.5, 0, 0], [0, 0.7, 0]])
        heads = centres[rng.integers(0, 3, size=K)]
        directions = rng.normal(size=(K, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        tails = heads + directions * rng.uniform(0.5, 7.0, size=(K, 1))
        skel = Skeleton(heads, tails, np.full(K, -1))
        expected = []
        for k in range(K):
            same = [j for j in range(K) if np.allclose(heads[j], heads[k], atol=0, rtol=0)]
            radius = min(np.linalg.norm(v - heads[k]) for v in V)
            if same[0] == k and len(same) >= 2:
                if all(np.linalg.norm(tails[j] - heads[j]) <= CO_HEADED_RADII * radius for j in same):
                    expected.append(same)
                else:
                    rejected += 1
        found += len(expected)
        assert [g.tolist() for g in co_headed_groups(skel, V)] == expected
    assert found and rejected  # both outcomes exercised


def test_merge_co_headed_against_a_loop(rng):
    n, K = 50, 6
    plain, param = rng.uniform(0.1, 2.0, size=(n, K)), rng.uniform(-0.5, 1.5, size=(n, K))
    skel = Skeleton(np.zeros((K, 3)), rng.normal(size=(K, 3)), np.array([-1, -1, -1, 1, 2, 3]))
    groups = [np.array([0, 1, 2])]
    merged_plain, merged_param, merged = merge_co_headed(plain, param, skel, groups)
    for i in range(n):
        j = min((0, 1, 2), key=lambda b: plain[i, b])
        assert merged_plain[i, 0] == plain[i, j] and merged_param[i, 0] == param[i, j]
        assert np.all(np.isinf(merged_plain[i, [1, 2]]))
        np.testing.assert_array_equal(merged_plain[i, 3:], plain[i, 3:])
    np.testing.assert_array_equal(merged.parents, [-1, -1, -1, 0, 0, 3])


@pytest.mark.skipif(SHARED_DATA is None, reason="needs the shared data folder")
def test_co_headed_groups_of_the_course_characters():
    """Context-aware's pelvis (three roots out of one point) and chest (neck and both
    clavicles) are groups; the hand's five metacarpals out of the wrist and the cylinder's
    two roots, long beside the body's thickness there, are not; auto_weights gives the
    later members no weight, silently."""
    c = load_shared("context-aware")
    groups = co_headed_groups(c.skeleton, c.mesh.vertices)
    assert [g.tolist() for g in groups] == [[0, 1, 2], [11, 12, 13]]
    for name in ("hand", "cylinder"):
        assert co_headed_groups(load_shared(name).skeleton, load_shared(name).mesh.vertices) == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        W = auto_weights(c.mesh, c.skeleton)
    assert np.all(W[:, [1, 2, 12, 13]] == 0)
    assert np.all(W[:, [0, 11]].max(axis=0) > 0.99)  # the first of each group carries the blob


def lbs_distance_to_artist(character, W):
    """Per vertex and frame (over every animation), |LBS(W) - LBS(artist)| / size."""
    import warpskin as ws

    out = []
    for name in character.animations:
        a = ws.animate(character, animation=name, weights=character.weights, dtype=np.float32)
        b = ws.animate(character, animation=name, weights=W, dtype=np.float32)
        out.append((np.linalg.norm(a - b, axis=-1) / character.mesh.size).ravel())
    return np.concatenate(out)


# measured (bench/auto_weights.py): mean Fox 0.278%, Soldier 0.208% (the target: 0.4%); p99
# Fox 2.77%, Soldier 1.85% (target 3%), max Fox 6.77%, Soldier 4.28% (target 8%)
@pytest.mark.parametrize("name, mean_bound", [("Fox", 0.004), ("Soldier", 0.004)])
def test_auto_weights_follow_the_artist_weights_of_gltf_rigs(name, mean_bound):
    from warpskin.character import load_gltf_character

    path = SHARED_DATA / "gltf" / f"{name}.glb"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    c = load_gltf_character(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        W = auto_weights(c.mesh, c.skeleton)
    assert W.min() >= -1e-9 and W.max() <= 1 + 1e-9
    np.testing.assert_allclose(W.sum(axis=1), 1, atol=1e-9)  # no vertex left unweighted
    d = lbs_distance_to_artist(c, W)
    assert d.mean() <= mean_bound
    assert np.percentile(d, 99) <= 0.03 and d.max() <= 0.08
    if name == "Fox":
        # the surface-aware rule beats the nearest-bone rule on the same solve (Fox 0.278% vs 0.790%;
        # Soldier 0.208% vs 0.521%, left out here for time)
        plain = lbs_distance_to_artist(c, auto_weights(c.mesh, c.skeleton, handles="nearest"))
        assert d.mean() < plain.mean()


def test_auto_weights_rejects_unknown_rule():
    c = load_shared("cylinder")
    with pytest.raises(ValueError, match="handles must be one of"):
        auto_weights(c.mesh, c.skeleton, handles="heat")
    with pytest.raises(ValueError, match="blend must lie in"):
        auto_weights(c.mesh, c.skeleton, blend=-0.1)


def test_child_counts_against_a_loop(rng):
    skel = random_forest(rng, 12, num_roots=3)
    expected = [sum(1 for c in range(12) if skel.parents[c] == b) for b in range(12)]
    np.testing.assert_array_equal(skel.child_counts(), expected)
