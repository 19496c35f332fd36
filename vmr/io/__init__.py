"""File formats: meshes (:mod:`vmr.io.mesh`)."""

from .mesh import MeshData, read_mesh, write_glb, write_obj, write_textured_obj

__all__ = ["MeshData", "read_mesh", "write_obj", "write_textured_obj", "write_glb"]
