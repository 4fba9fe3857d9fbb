"""warpskin's benchmarks, one file per concept (run.py: skinning, weights and
stitching against peers, and the shared harness; gltf.py, export.py, batched.py,
faces.py, anchoring.py, memory.py, blender_check.py). Installed as warpskin.bench
so that ``warpskin bench [NAME] -- OPTIONS`` runs them from a wheel too."""
