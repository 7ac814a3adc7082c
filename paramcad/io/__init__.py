"""Files: atomic writes, STEP AP242 with metadata."""

from paramcad.io.atomic import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic
from paramcad.io.step import StepPart, read_step, step_schema, write_step

__all__ = [
    "StepPart",
    "atomic_path",
    "read_step",
    "step_schema",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_step",
    "write_text_atomic",
]
