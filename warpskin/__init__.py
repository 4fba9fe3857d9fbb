"""warpskin: skeletal animation of triangle meshes with NVIDIA Warp kernels.

Importing warpskin is light: Warp initializes on the first kernel launch, and
pyvista loads only when something renders. Public names load on first use.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys

__version__ = "0.1.0"


def _source_tree_kernels():
    """Installed, kernels/ ships as warpskin/kernels. Run from a source checkout
    (python -m warpskin.cli, scripts in the repo root), it sits beside warpskin/:
    register it as warpskin.kernels so both layouts import the same way."""
    here = os.path.dirname(os.path.abspath(__file__))
    if "warpskin.kernels" in sys.modules or os.path.isdir(os.path.join(here, "kernels")):
        return
    try:
        if importlib.util.find_spec("warpskin.kernels") is not None:
            return  # an installer's path hook (e.g. an editable install) maps it
    except (ImportError, ValueError):
        pass
    init = os.path.join(os.path.dirname(here), "kernels", "__init__.py")
    if os.path.isfile(init):
        spec = importlib.util.spec_from_file_location(
            "warpskin.kernels", init, submodule_search_locations=[os.path.dirname(init)]
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules["warpskin.kernels"] = module
        spec.loader.exec_module(module)
        # the import system binds a submodule on its parent; do the same, so that
        # `import warpskin.kernels` followed by `warpskin.kernels.X` works here too
        sys.modules[__name__].kernels = module


_source_tree_kernels()

# public name -> module that defines it
_EXPORTS = {
    "Mesh": "mesh",
    "Skeleton": "skeleton",
    "Animation": "animation",
    "Character": "character",
    "Example": "character",
    "load_character": "character",
    "save_character": "character",
    "forward_kinematics": "kinematics",
    "select_handles": "handles",
    "auto_weights": "automatic_weights",
    "harmonic_weights": "weights",
    "HarmonicSolver": "weights",
    "save_weights": "weights",
    "load_weights": "weights",
    "Skinner": "skinning",
    "ContextDeformer": "context",
    "demo_character": "demo",
    "animate": "playback",
    "frame_times": "playback",
    "BonePose": "pose",
    "Rig": "rig",
    "KeyframeClip": "clips",
    "GltfError": "gltf",
    "save_gltf": "gltf_export",
    "save_usd": "usd_export",
    "iter_frames": "playback",
    "fit_pose": "fitting",
    "clip_pose": "pose_clips",
    "pose_clip": "pose_clips",
    "PoseFit": "fitting",
    "fit_weights": "decomposition",
    "WeightFit": "decomposition",
    "Motion": "motion",
    "load_motion": "motion",
    "joint_positions": "motion",
    "save_bvh": "motion",
    "retarget": "retargeting",
    "batch": "batches",
    "run_job": "jobs",
    "view": "viewer",
}

# names that were top-level and now live only in their modules: the old spelling
# still works for one release, with a DeprecationWarning naming the new one
_MOVED = {
    "axis_angle_to_quaternion": "rotations",
    "euler_to_quaternion": "rotations",
    "from_dual_quaternion": "rotations",
    "matrix_to_quaternion": "rotations",
    "quaternion_to_axis_angle": "rotations",
    "quaternion_to_euler": "rotations",
    "quaternion_to_matrix": "rotations",
    "to_dual_quaternion": "rotations",
    "validate_quaternions": "rotations",
    "read_dmat": "io",
    "write_dmat": "io",
    "read_obj": "io",
    "write_obj": "io",
    "read_skel": "io",
    "write_skel": "io",
    "face_weights": "weights",
    "prune_influences": "weights",
    "posed_bones": "kinematics",
    "skin_lbs": "skinning",
    "skin_dqs": "skinning",
    "skin_faces": "skinning",
    "PoissonStitcher": "stitching",
    "PoseFitter": "pose_fitter",
    "context_deform": "context",
    "pose_distance": "pose_space",
    "PoseSpaceWeights": "pose_space",
    "read_gltf": "gltf",
    "read_jobs": "job_spec",
    "read_bvh": "bvh",
    "FrameReplay": "replay",
    "LocalPose": "rig",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value
        return value
    if name in _MOVED:
        import warnings

        warnings.warn(
            f"warpskin.{name} moves to warpskin.{_MOVED[name]}.{name}; the top-level name goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(f".{_MOVED[name]}", __name__), name)
    if importlib.util.find_spec(f"{__name__}.{name}") is not None:  # a module: ws.io, ws.rotations, ...
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'warpskin' has no attribute {name!r}")


def __dir__():
    return __all__
