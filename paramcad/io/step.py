"""STEP AP242 through XCAF, with the part's parameters as named data.

build123d's own exporter writes AP214 (its header step resets the schema), so
we write through an XDE document: ``TDataStd_Name`` for the product name and
``TDataStd_NamedData`` for metadata, written as STEP general properties
(metadata mode) and read back by ``STEPCAFControl_Reader`` in meta mode.
The schema must be set to AP242DIS *after* the writer is created; set before,
it is silently reset to AP214IS (../shared/notes/dependencies.md).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from paramcad.errors import FileFormatError, GeometryError
from paramcad.io.atomic import atomic_path

log = logging.getLogger("paramcad.io")

__all__ = ["StepPart", "ReadBack", "STEP_UNCERTAINTIES", "write_step", "write_until_valid", "read_step", "step_schema",
           "step_uncertainty"]

AP242_HEADER = "AP242_MANAGED_MODEL_BASED_3D_ENGINEERING_MIM_LF"
KEYS_KEY = "paramcad:keys"  # JSON list of the metadata keys, so they can be enumerated on read
FLOATS_KEY = "paramcad:floats"  # JSON {key: repr(value)}: STEP writes reals with ~12 digits, this is exact
# The length uncertainties (mm) tried in turn; None is OCCT's own choice (the shape's average
# tolerance, rounded: 0.05 or 0.1 mm on the 2,048-point benchmark parts). A reader heals the
# shape at the file's uncertainty (edges shorter than it degenerate, pcurves further than it
# from their 3D curve are projected again), and which value a tolerant solid survives is
# erratic: of 14 benchmark files (sessions 11, 12) OCCT's choice read back valid for 12, 0.01 mm
# for 12 others (the radome it broke reads back valid at 0.01 mm, a hub cap it kept breaks);
# docs/benchmarks.md, session 13.
STEP_UNCERTAINTIES: tuple[float | None, ...] = (None, 0.01, 1e-3)


@dataclass(frozen=True)
class StepPart:
    """What ``read_step`` returns: the shape, its name and its metadata."""

    shape: Any  # OCP TopoDS_Shape
    name: str
    metadata: dict[str, Any]


@dataclass(frozen=True)
class ReadBack:
    """One write of :func:`write_until_valid` as OCCT's reader saw it.

    uncertainty : the length uncertainty the file was written at, mm (None: OCCT's choice).
    shape : the shape read back (None: no solid came back). valid : it is BRepCheck-valid.
    """

    uncertainty: float | None
    shape: Any | None
    valid: bool


def _quiet_occ() -> None:
    """Keep OCCT's info messages ("Step File Name ... Write Done") off stdout."""
    from OCP.Message import Message, Message_Gravity

    printers = Message.DefaultMessenger_s().Printers()
    for i in range(1, printers.Length() + 1):
        printers.Value(i).SetTraceLevel(Message_Gravity.Message_Fail)


def _to_shape(solid: Any) -> Any:
    return getattr(solid, "wrapped", solid)


def _revolutions_as_bsplines(shape: Any) -> Any:
    """``shape`` with every surface of revolution converted to a B-spline surface.

    OCCT's STEP writer loses some surfaces of revolution: a radome family part
    (seed 0) read back with one face contributing nothing, volume -1.9e6
    instead of 2.1e5 mm^3, and gmsh read the same broken file. Converted
    first (``ShapeCustom.ConvertToBSpline``, revolutions only), it reads back
    valid, with volume and area within 2e-7 of the original (BRepGProp, 1e-9).
    Shapes without such faces are returned unchanged.
    """
    from OCP.BRep import BRep_Tool
    from OCP.Geom import Geom_SurfaceOfRevolution
    from OCP.ShapeCustom import ShapeCustom
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    exp = TopExp_Explorer(shape, TopAbs_FACE)
    while exp.More():
        surf = BRep_Tool.Surface_s(TopoDS.Face(exp.Current()))
        base = getattr(surf, "BasisSurface", None)  # trimmed / offset wrappers
        if isinstance(surf, Geom_SurfaceOfRevolution) or isinstance(base() if base else None,
                                                                     Geom_SurfaceOfRevolution):
            return ShapeCustom.ConvertToBSpline_s(shape, False, True, False, False)
        exp.Next()
    return shape


def _new_document() -> Any:
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFApp import XCAFApp_Application

    app = XCAFApp_Application.GetApplication_s()
    doc = TDocStd_Document(TCollection_ExtendedString("XmlXCAF"))
    app.InitDocument(doc)
    return doc


def write_step(solid: Any, path: str | Path, name: str = "part", metadata: Mapping[str, Any] | None = None,
               uncertainty: float | None = None, verify: bool = True) -> Path:
    """Write ``solid`` as STEP AP242 with ``metadata`` stored as named data.

    Numbers are stored as reals (plus their exact repr, STEP keeps ~12
    digits), integers as integers, booleans with a ``bool:`` marker, everything
    else as JSON strings, so ``read_step`` returns the same values. Surfaces of
    revolution are written as B-splines (see ``_revolutions_as_bsplines``).

    uncertainty : the file's length uncertainty (mm), the precision a reader
        heals the shape at; None tries ``STEP_UNCERTAINTIES`` in turn.
    verify : read a file that holds a solid back with OCCT's reader and keep
        the first uncertainty whose solid reads back BRepCheck-valid (with
        ``uncertainty=None``; a warning is logged and the first is kept when
        none does). With ``verify=False`` or a given uncertainty, one write.
    The write is atomic.
    """
    if uncertainty is not None and not (isinstance(uncertainty, (int, float)) and not isinstance(uncertainty, bool)
                                        and math.isfinite(uncertainty) and uncertainty > 0):
        raise ValueError(f"write_step: uncertainty must be a finite length > 0 mm, got {uncertainty!r}")
    _quiet_occ()
    shape = _to_shape(solid)
    if shape is None or shape.IsNull():
        raise GeometryError("write_step: the shape is empty")
    shape = _revolutions_as_bsplines(shape)
    doc = _document(shape, name, dict(metadata or {}))
    target = Path(path)
    tries = (uncertainty,) if uncertainty is not None else STEP_UNCERTAINTIES if verify else (None,)
    check = verify and uncertainty is None and len(tries) > 1 and _has_solid(shape)
    with atomic_path(target, suffix=".step") as tmp:
        if not check:
            _write_document(doc, name, tmp, target, tries[0])
        elif not write_until_valid(lambda u: _write_document(doc, name, tmp, target, u), tmp, tries)[-1].valid:
            log.warning("write_step: %s reads back invalid at every uncertainty tried (%s); written at the first",
                        target.name, ", ".join(str(u or "OCCT's") for u in tries))
            _write_document(doc, name, tmp, target, tries[0])
    return target


def _document(shape: Any, name: str, metadata: dict[str, Any]) -> Any:
    """An XDE document holding ``shape`` with its name and ``metadata`` as named data."""
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name, TDataStd_NamedData
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    doc = _new_document()
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    label = tool.AddShape(shape, False)
    TDataStd_Name.Set_s(label, TCollection_ExtendedString(name))
    data = TDataStd_NamedData.Set_s(label)
    data.SetString(TCollection_ExtendedString(KEYS_KEY), TCollection_ExtendedString(json.dumps(list(metadata))))
    exact = {str(k): repr(float(v)) for k, v in metadata.items()
             if isinstance(v, float) and not isinstance(v, bool) and math.isfinite(v)}
    data.SetString(TCollection_ExtendedString(FLOATS_KEY), TCollection_ExtendedString(json.dumps(exact)))
    for key, value in metadata.items():
        k = TCollection_ExtendedString(str(key))
        if isinstance(value, bool):
            data.SetString(k, TCollection_ExtendedString("bool:" + ("1" if value else "0")))
        elif isinstance(value, int):
            data.SetInteger(k, int(value))
        elif isinstance(value, float) and math.isfinite(value):
            data.SetReal(k, float(value))
        else:
            data.SetString(k, TCollection_ExtendedString("json:" + json.dumps(value, sort_keys=True)))
    return doc


def _write_document(doc: Any, name: str, tmp: Path, target: Path, uncertainty: float | None) -> None:
    """One STEP write of ``doc`` to ``tmp`` (AP242 checked), at ``uncertainty`` mm (None: OCCT's)."""
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Interface import Interface_Static
    from OCP.STEPCAFControl import STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_AsIs

    writer = STEPCAFControl_Writer()
    writer.SetNameMode(True)
    writer.SetMetadataMode(True)
    if uncertainty is None:  # SetTolerance is a session setting: undo an earlier one
        writer.ChangeWriter().UnsetTolerance()
    else:
        writer.ChangeWriter().SetTolerance(float(uncertainty))
    Interface_Static.SetCVal_s("write.step.schema", "AP242DIS")
    Interface_Static.SetCVal_s("write.step.product.name", name)
    if not writer.Transfer(doc, STEPControl_AsIs):
        raise GeometryError(f"write_step: STEP transfer of {name!r} failed")
    if writer.Write(str(tmp)) != IFSelect_RetDone:
        raise OSError(f"write_step: could not write {target}")
    head = tmp.read_text(errors="replace")[:4000]
    if AP242_HEADER not in head:
        raise GeometryError(f"write_step: header of {target} does not name AP242")


def _has_solid(shape: Any) -> bool:
    from OCP.TopAbs import TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer

    return TopExp_Explorer(shape, TopAbs_SOLID).More()


def _read_back(path: Path) -> tuple[Any | None, bool]:
    """OCCT's STEP reader on ``path``: the shape (None when no solid comes back) and whether it is BRepCheck-valid."""
    from OCP.BRepCheck import BRepCheck_Analyzer

    try:
        shape = read_step(path).shape
    except FileFormatError:
        return None, False
    return shape, bool(BRepCheck_Analyzer(shape).IsValid())


def write_until_valid(write: Callable[[float | None], Any], path: str | Path,
                      tries: Sequence[float | None] = STEP_UNCERTAINTIES) -> tuple[ReadBack, ...]:
    """Call ``write(u)`` (which writes a STEP file to ``path`` at uncertainty ``u``) for each
    of ``tries`` and read the file back, until a solid reads back BRepCheck-valid.

    Returns every read back, in order: the last is the valid one, or none is valid.
    The file at ``path`` is the last one written.
    """
    out: list[ReadBack] = []
    for u in tries:
        write(u)
        shape, valid = _read_back(Path(path))
        out.append(ReadBack(u, shape, valid))
        if valid:
            break
        log.info("write_until_valid: %s read back invalid at uncertainty %s", Path(path).name, u or "OCCT's")
    return tuple(out)


def step_schema(path: str | Path) -> str:
    """The FILE_SCHEMA named in a STEP file's header."""
    text = Path(path).read_text(errors="replace")[:8000]
    start = text.find("FILE_SCHEMA")
    if start < 0:
        raise FileFormatError(f"{path}: no FILE_SCHEMA in the header")
    return text[start: text.find(";", start)].split("'")[1].split()[0]


def step_uncertainty(path: str | Path) -> float:
    """The length uncertainty (mm) a STEP file states (its first UNCERTAINTY_MEASURE_WITH_UNIT)."""
    import re

    text = Path(path).read_text(errors="replace")
    m = re.search(r"UNCERTAINTY_MEASURE_WITH_UNIT\s*\(\s*LENGTH_MEASURE\s*\(\s*([-+0-9.eE]+)", text)
    if m is None:
        raise FileFormatError(f"{path}: no length uncertainty in the file")
    return float(m.group(1))


def read_step(path: str | Path) -> StepPart:
    """Read a STEP file written by ``write_step`` (or any STEP with one solid)."""
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.TDataStd import TDataStd_Name, TDataStd_NamedData
    from OCP.collections import Sequence_TDF_Label as TDF_LabelSequence
    from OCP.STEPCAFControl import STEPCAFControl_Reader
    from OCP.TopAbs import TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    p = Path(path)
    if not p.is_file() or p.stat().st_size == 0:
        raise FileFormatError(f"{p}: missing or empty STEP file")
    head = p.read_bytes()[:64]
    if not head.lstrip().startswith(b"ISO-10303-21"):
        raise FileFormatError(f"{p}: not a STEP file (no ISO-10303-21 header)")
    _quiet_occ()
    reader = STEPCAFControl_Reader()
    from OCP.Interface import Interface_Static

    Interface_Static.SetIVal_s("read.precision.mode", 0)  # heal at the file's own uncertainty
    reader.SetNameMode(True)
    reader.SetMetaMode(True)
    if reader.ReadFile(str(p)) != IFSelect_RetDone:
        raise FileFormatError(f"{p}: the STEP reader could not parse the file")
    doc = _new_document()
    if not reader.Transfer(doc):
        raise FileFormatError(f"{p}: the STEP reader could not transfer the file")
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    labels = TDF_LabelSequence()
    tool.GetFreeShapes(labels)
    if labels.Length() == 0:
        raise FileFormatError(f"{p}: the STEP file holds no shape")
    label = labels.Value(1)
    shape = tool.GetShape_s(label)
    exp = TopExp_Explorer(shape, TopAbs_SOLID)
    if not exp.More():
        raise FileFormatError(f"{p}: the STEP file holds no solid")
    name = ""
    name_attr = TDataStd_Name()
    if label.FindAttribute(TDataStd_Name.GetID_s(), name_attr):
        name = name_attr.Get().ToExtString()
    meta: dict[str, Any] = {}
    data = TDataStd_NamedData()
    if label.FindAttribute(TDataStd_NamedData.GetID_s(), data):
        meta.update(_named_data(data))
    return StepPart(shape=shape, name=name, metadata=meta)


def _named_data(data: Any) -> dict[str, Any]:
    """Decode the named data written by ``write_step`` (keys listed under KEYS_KEY)."""
    from OCP.TCollection import TCollection_ExtendedString as E

    if not data.HasString(E(KEYS_KEY)):
        return {}
    keys = json.loads(data.GetString(E(KEYS_KEY)).ToExtString())
    exact = json.loads(data.GetString(E(FLOATS_KEY)).ToExtString()) if data.HasString(E(FLOATS_KEY)) else {}
    out: dict[str, Any] = {}
    for key in keys:
        k = E(key)
        if data.HasReal(k):
            real = float(data.GetReal(k))
            # the exact value, unless another tool changed the real since (then the real wins)
            full = float(exact[key]) if key in exact else real
            out[key] = full if abs(full - real) <= 1e-9 * max(abs(real), 1e-300) else real
        elif data.HasInteger(k):
            out[key] = int(data.GetInteger(k))
        elif data.HasString(k):
            text = data.GetString(k).ToExtString()
            if text.startswith("bool:"):
                out[key] = text == "bool:1"
            elif text.startswith("json:"):
                out[key] = json.loads(text[5:])
            else:
                out[key] = text
    return out
