"""How the batched kernels store their points (@wp.func)."""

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
