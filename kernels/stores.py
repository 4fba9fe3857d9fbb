"""How the batched kernels store their points (@wp.func).

The frame loops take their point's address once and step it by one frame's bytes
(:func:`point_address`, :func:`frame_bytes`, :func:`store_streaming_at`): indexing
``posed[frame * n + i]`` again every frame costs index arithmetic, a bounds check and a
64-bit address each time, instructions a frame loop that is bound by issuing them cannot
spare (bench/sass_loops.py counts them).
"""

import warp as wp


@wp.func_native("""
wp::vec3& slot = wp::index(out, index);
#if defined(__CUDA_ARCH__)
    // evict-first (st.global.cs): the points are not read again by this launch, so
    // they need not displace the bones' rows and the influences from L2
    float* p = reinterpret_cast<float*>(&slot);
    __stcs(p, value[0]);
    __stcs(p + 1, value[1]);
    __stcs(p + 2, value[2]);
#else
    slot = value;
#endif
""")
def store_streaming(out: wp.array(dtype=wp.vec3), index: int, value: wp.vec3):
    """out[index] = value (out: any 1-D vec3 array, strided too); on CUDA as three
    evict-first stores."""
    ...


@wp.func_native("""
return (uint64_t)(&wp::index(out, index));
""")
def point_address(out: wp.array(dtype=wp.vec3), index: int) -> wp.uint64:
    """The address of out[index] (bounds-checked as an index is), for :func:`store_streaming_at`."""
    ...


@wp.func_native("""
return (uint64_t)n * (uint64_t)out.strides[0];
""")
def frame_bytes(out: wp.array(dtype=wp.vec3), n: int) -> wp.uint64:
    """The bytes between out[f * n + i] and out[(f + 1) * n + i] (out strided too)."""
    ...


@wp.func_native("""
float* p = reinterpret_cast<float*>(address);
#if defined(__CUDA_ARCH__)
    __stcs(p, value[0]);
    __stcs(p + 1, value[1]);
    __stcs(p + 2, value[2]);
#else
    p[0] = value[0];
    p[1] = value[1];
    p[2] = value[2];
#endif
""")
def store_streaming_at(address: wp.uint64, value: wp.vec3):
    """The point at ``address`` (from :func:`point_address`) = value, evict-first on CUDA
    as :func:`store_streaming`."""
    ...
