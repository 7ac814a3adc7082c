"""Files: atomic writes, STEP AP242 with metadata, meshes (STL/PLY/3MF), point clouds."""

from paramcad.io.atomic import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic
from paramcad.io.clouds import read_point_cloud, read_point_cloud_normals, write_point_cloud
from paramcad.io.meshes import read_mesh, write_mesh
from paramcad.io.step import StepPart, read_step, step_schema, step_uncertainty, write_step

__all__ = [
    "StepPart",
    "atomic_path",
    "read_mesh",
    "read_point_cloud",
    "read_point_cloud_normals",
    "read_step",
    "step_schema",
    "step_uncertainty",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_mesh",
    "write_point_cloud",
    "write_step",
    "write_text_atomic",
]
