"""Writers: glTF 2.0 binary (:mod:`.gltf`) and BVH (:mod:`.bvh`)."""
from .gltf import write_glb, glb_bytes
from .bvh import write_bvh, bvh_text

__all__ = ["write_glb", "glb_bytes", "write_bvh", "bvh_text"]
