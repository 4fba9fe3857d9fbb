"""Generalized winding numbers (Jacobson et al. 2013), clusters far away approximated.

Float64: the exact term's atan2 of a triple product loses float32's digits for
triangles seen nearly edge-on.
"""

import warp as wp

FOUR_PI = wp.constant(wp.float64(12.566370614359172))


@wp.func
def triangle_solid_angle(a: wp.vec3d, b: wp.vec3d, c: wp.vec3d) -> wp.float64:
    """Signed solid angle of the triangle (a, b, c), corners relative to the viewpoint
    (Van Oosterom and Strackee 1983); positive seen from behind its normal (b-a) x (c-a)."""
    la = wp.length(a)
    lb = wp.length(b)
    lc = wp.length(c)
    numerator = wp.dot(a, wp.cross(b, c))
    denominator = la * lb * lc + wp.dot(a, b) * lc + wp.dot(b, c) * la + wp.dot(c, a) * lb
    return wp.float64(2.0) * wp.atan2(numerator, denominator)


@wp.kernel
def measure_triangles(
    vertices: wp.array(dtype=wp.vec3d),
    faces: wp.array2d(dtype=wp.int32),
    start: int,
    centroids: wp.array(dtype=wp.vec3d),
    normals: wp.array(dtype=wp.vec3d),
    areas: wp.array(dtype=wp.float64),
):
    """Centroid, area-weighted normal 1/2 (b - a) x (c - a) and area of each triangle."""
    t = wp.tid() + start
    a = vertices[faces[t, 0]]
    b = vertices[faces[t, 1]]
    c = vertices[faces[t, 2]]
    centroids[t] = (a + b + c) / wp.float64(3.0)
    normal = wp.float64(0.5) * wp.cross(b - a, c - a)
    normals[t] = normal
    areas[t] = wp.length(normal)


@wp.kernel
def grid_cells(
    points: wp.array(dtype=wp.vec3d),
    low: wp.vec3d,
    cell: wp.float64,
    span: wp.vec3i,
    start: int,
    cells: wp.array(dtype=wp.int64),
):
    """Index of the grid cell (of size ``cell``, from the corner ``low``, span cells per
    axis) that holds each point, x-major."""
    i = wp.tid() + start
    p = (points[i] - low) / cell
    x = wp.min(wp.int64(wp.floor(p[0])), wp.int64(span[0] - 1))
    y = wp.min(wp.int64(wp.floor(p[1])), wp.int64(span[1] - 1))
    z = wp.min(wp.int64(wp.floor(p[2])), wp.int64(span[2] - 1))
    cells[i] = (x * wp.int64(span[1]) + y) * wp.int64(span[2]) + z


@wp.kernel
def summarize_clusters(
    vertices: wp.array(dtype=wp.vec3d),
    faces: wp.array2d(dtype=wp.int32),
    centroids: wp.array(dtype=wp.vec3d),
    normals: wp.array(dtype=wp.vec3d),
    areas: wp.array(dtype=wp.float64),
    order: wp.array(dtype=wp.int32),
    cluster_starts: wp.array(dtype=wp.int32),
    start: int,
    centers: wp.array(dtype=wp.vec3d),
    cluster_normals: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
):
    """Per cluster (its triangles order[cluster_starts[c]:cluster_starts[c + 1]]): the
    area-weighted center, the summed area-weighted normal, and the radius of the sphere
    about the center that holds its triangles."""
    cluster = wp.tid() + start
    first = cluster_starts[cluster]
    last = cluster_starts[cluster + 1]
    weighted = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
    normal = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
    area = wp.float64(0.0)
    for k in range(first, last):
        t = order[k]
        a = areas[t]
        weighted += a * centroids[t]
        normal += normals[t]
        area += a
    center = centroids[order[first]]
    if area > wp.float64(0.0):
        center = weighted / area
    radius = wp.float64(0.0)
    for k in range(first, last):
        t = order[k]
        for corner in range(3):
            radius = wp.max(radius, wp.length(vertices[faces[t, corner]] - center))
    centers[cluster] = center
    cluster_normals[cluster] = normal
    radii[cluster] = radius


@wp.kernel
def sum_solid_angles(
    points: wp.array(dtype=wp.vec3d),
    vertices: wp.array(dtype=wp.vec3d),
    faces: wp.array2d(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    cluster_starts: wp.array(dtype=wp.int32),
    centers: wp.array(dtype=wp.vec3d),
    cluster_normals: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    far_factor: wp.float64,
    start: int,
    winding: wp.array(dtype=wp.float64),
):
    """Winding number of each point: the exact solid angles of the triangles of near
    clusters, a dipole (area-weighted normal N at the cluster's center p:
    N . (p - q) / |p - q|^3) for a cluster farther than far_factor x its radius.

    points : (q,); vertices, faces : the mesh; order, cluster_starts : the triangles of
    each cluster (as summarize_clusters); centers, cluster_normals, radii : (C,);
    winding : out (q,)
    """
    i = wp.tid() + start
    q = points[i]
    total = wp.float64(0.0)
    for cluster in range(centers.shape[0]):
        offset = centers[cluster] - q
        distance = wp.length(offset)
        if distance > far_factor * radii[cluster]:
            total += wp.dot(cluster_normals[cluster], offset) / (distance * distance * distance)
        else:
            for k in range(cluster_starts[cluster], cluster_starts[cluster + 1]):
                t = order[k]
                total += triangle_solid_angle(
                    vertices[faces[t, 0]] - q, vertices[faces[t, 1]] - q, vertices[faces[t, 2]] - q
                )
    winding[i] = total / FOUR_PI
