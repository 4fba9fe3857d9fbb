"""Intrinsic triangulations: edge flips to the intrinsic Delaunay triangulation.

A triangulation here is a halfedge array: face f has corners ``corner_vertices[3f + c]``
(c = 0, 1, 2) and halfedge ``3f + c`` runs from corner c to corner c + 1 (mod 3);
``twins[h]`` is the halfedge on the other side of h's edge (-1: none, never flipped) and
``lengths[h]`` its intrinsic length (equal on both sides). A flip keeps the two faces'
slots and rewrites their corners, so faces may come to share two edges or a vertex
twice (a Delta-complex): the flips only read lengths, never positions.

Float64 throughout: the flipped length comes from a 2D layout of two triangles, and
float32 cancels there on the thin triangles that need flipping.
"""

import warp as wp


@wp.func
def corner_cotangent(opposite: wp.float64, side_a: wp.float64, side_b: wp.float64) -> wp.float64:
    """cot of a triangle's angle between sides a and b (opposite the side ``opposite``),
    from its three lengths: (a^2 + b^2 - o^2) / (4 area), area by Heron's formula."""
    s = (
        (opposite + side_a + side_b)
        * (-opposite + side_a + side_b)
        * (opposite - side_a + side_b)
        * (opposite + side_a - side_b)
    )
    area4 = wp.sqrt(wp.max(s, wp.float64(1e-300)))  # 4 * area
    return (side_a * side_a + side_b * side_b - opposite * opposite) / area4


@wp.func
def halfedge_cotangent(lengths: wp.array(dtype=wp.float64), h: int) -> wp.float64:
    """cot of the angle opposite halfedge h in its face."""
    f3 = (h // 3) * 3
    c = h - f3
    return corner_cotangent(lengths[h], lengths[f3 + (c + 1) % 3], lengths[f3 + (c + 2) % 3])


@wp.func
def moved_halfedge(h: int, o0: int, o1: int, o2: int, o3: int, n0: int, n1: int, n2: int, n3: int) -> int:
    """Where halfedge h sits after a flip that moved o_q to n_q (h itself if not moved)."""
    out = h
    if h == o0:
        out = n0
    elif h == o1:
        out = n1
    elif h == o2:
        out = n2
    elif h == o3:
        out = n3
    return out


@wp.func
def layout_apex(base: wp.float64, from_start: wp.float64, from_end: wp.float64, side: wp.float64) -> wp.vec2d:
    """The apex of a triangle on the base (0, 0)-(base, 0) with these side lengths, above
    (side = 1) or below (side = -1) the base."""
    x = (base * base + from_start * from_start - from_end * from_end) / (wp.float64(2.0) * base)
    y = wp.sqrt(wp.max(from_start * from_start - x * x, wp.float64(0.0)))
    return wp.vec2d(x, side * y)


@wp.kernel
def flip_to_delaunay(
    tolerance: wp.float64,
    max_flips: int,
    corner_vertices: wp.array(dtype=wp.int32),
    twins: wp.array(dtype=wp.int32),
    lengths: wp.array(dtype=wp.float64),
    stack: wp.array(dtype=wp.int32),
    queued: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """Lawson's flips, one thread (launch dim 1): an edge whose cotangent weight
    1/2 (cot alpha + cot beta) is below -tolerance is flipped, and its quad's four outer
    edges are checked again, until none is left (or max_flips: counts[1] = 1).

    corner_vertices, twins, lengths : (3c,) the triangulation (module docstring), updated
    stack : (3c,) halfedges to check, counts[0] of them on entry; queued : (3c,) 1 where on it
    counts : (2,) in: stack size; out: [flips made, 1 if max_flips stopped it]
    """
    top = counts[0]
    flips = int(0)
    while top > 0 and flips < max_flips:
        top -= 1
        h = int(stack[top])
        queued[h] = 0
        t = int(twins[h])
        if t < 0:
            continue
        face_a = h // 3
        face_b = t // 3
        if face_a == face_b:
            continue
        weight = wp.float64(0.5) * (halfedge_cotangent(lengths, h) + halfedge_cotangent(lengths, t))
        if weight >= -tolerance:
            continue
        # face A = (i, j, k) with h: i -> j; face B = (j, i, l) with t: j -> i
        a0 = face_a * 3
        b0 = face_b * 3
        ca = h - a0
        cb = t - b0
        a_jk = a0 + (ca + 1) % 3
        a_ki = a0 + (ca + 2) % 3
        b_il = b0 + (cb + 1) % 3
        b_lj = b0 + (cb + 2) % 3
        i = corner_vertices[h]
        j = corner_vertices[a_jk]
        k = corner_vertices[a_ki]
        l = corner_vertices[b_lj]
        l_ij = lengths[h]
        l_jk = lengths[a_jk]
        l_ki = lengths[a_ki]
        l_il = lengths[b_il]
        l_lj = lengths[b_lj]
        # i at the origin, j on the x axis, k above, l below: the new edge runs k - l
        apex_k = layout_apex(l_ij, l_ki, l_jk, wp.float64(1.0))
        apex_l = layout_apex(l_ij, l_il, l_lj, wp.float64(-1.0))
        l_kl = wp.length(apex_k - apex_l)
        if not wp.isfinite(l_kl) or l_kl <= wp.float64(0.0):
            continue
        # the outer halfedges (k->i, i->l, l->j, j->k) move to the new faces'
        # slots: A' = (k, i, l), B' = (l, j, k), the new edge in slot 2 of each
        t0 = int(twins[a_ki])
        t1 = int(twins[b_il])
        t2 = int(twins[b_lj])
        t3 = int(twins[a_jk])
        n0 = a0
        n1 = a0 + 1
        n2 = b0
        n3 = b0 + 1
        corner_vertices[a0] = k
        corner_vertices[a0 + 1] = i
        corner_vertices[a0 + 2] = l
        corner_vertices[b0] = l
        corner_vertices[b0 + 1] = j
        corner_vertices[b0 + 2] = k
        lengths[n0] = l_ki
        lengths[n1] = l_il
        lengths[n2] = l_lj
        lengths[n3] = l_jk
        lengths[a0 + 2] = l_kl
        lengths[b0 + 2] = l_kl
        twins[a0 + 2] = b0 + 2
        twins[b0 + 2] = a0 + 2
        m0 = moved_halfedge(t0, a_ki, b_il, b_lj, a_jk, n0, n1, n2, n3)
        m1 = moved_halfedge(t1, a_ki, b_il, b_lj, a_jk, n0, n1, n2, n3)
        m2 = moved_halfedge(t2, a_ki, b_il, b_lj, a_jk, n0, n1, n2, n3)
        m3 = moved_halfedge(t3, a_ki, b_il, b_lj, a_jk, n0, n1, n2, n3)
        twins[n0] = m0
        twins[n1] = m1
        twins[n2] = m2
        twins[n3] = m3
        if m0 >= 0:
            twins[m0] = n0
        if m1 >= 0:
            twins[m1] = n1
        if m2 >= 0:
            twins[m2] = n2
        if m3 >= 0:
            twins[m3] = n3
        flips += 1
        # the four outer edges may have stopped being Delaunay
        for q in range(4):
            x = n0
            if q == 1:
                x = n1
            elif q == 2:
                x = n2
            elif q == 3:
                x = n3
            tx = twins[x]
            already = queued[x] != 0
            if tx >= 0:
                already = already or queued[tx] != 0
            if not already:
                stack[top] = x
                queued[x] = 1
                top += 1
    counts[0] = flips
    counts[1] = int(0)
    if top > 0:
        counts[1] = int(1)
