"""Triangle meshes: the ``Mesh`` value type, file formats, topology, cleanup, decimation, samples.

- ``mesh``: ``Mesh`` (read-only ``V (n,3) float64``, ``F (m,3) int64``), ``load_mesh``, ``save_mesh``
- ``io``: reading and writing OBJ, OFF, PLY and STL (``parsing``, ``ply``, ``stl`` hold the details)
- ``textured_io``: writing textured meshes (OBJ + MTL + PNG, glTF binary ``.glb``)
- ``topology``: edges, boundary loops, components, non-manifold vertices, ``mesh_info``
- ``cleanup``: repair through pymeshlab, with a per-step report and the old-to-new vertex map
- ``simplify``: decimation through fast-simplification, with the fine-to-coarse vertex map
- ``samples``: the project's own sample meshes and drags, generated
"""

from igl_face.mesh.mesh import Mesh, load_mesh, save_mesh, validate_arrays

__all__ = ["Mesh", "load_mesh", "save_mesh", "validate_arrays"]
