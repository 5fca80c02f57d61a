"""The hand-built arrow columns: rerun component columns made as arrow arrays directly (rerun's
archetype helpers convert row by row), and the sends of them the writer and the scene make.

A `rec` below is the writer's recordings, or anything else with rerun's send_columns."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import rerun as rr


class Column:
    """The smallest rerun ComponentColumn: an arrow list array (one list per row) under a descriptor."""

    def __init__(self, descriptor: rr.ComponentDescriptor, array: pa.Array):
        self._descriptor, self._array = descriptor, array

    def component_descriptor(self) -> rr.ComponentDescriptor:
        return self._descriptor

    def as_arrow_array(self) -> pa.Array:
        return self._array


def list_rows(values: pa.Array, n_rows: int) -> pa.ListArray:
    """`values` cut into n_rows lists of equal length."""
    width = len(values) // n_rows if n_rows else 0
    return pa.ListArray.from_arrays(pa.array(np.arange(n_rows + 1, dtype=np.int32) * width), values)


def list_column(descriptor: rr.ComponentDescriptor, values: np.ndarray) -> Column:
    """One row per leading index of values[n, ...]; each row the flattened rest, dtype unchanged."""
    return Column(descriptor, list_rows(pa.array(np.ascontiguousarray(values).reshape(-1)), len(values)))


def raw_descriptor(field: str) -> rr.ComponentDescriptor:
    return rr.ComponentDescriptor(f"raw:{field}")


def archetype_field(archetype: str, field: str, component: str) -> rr.ComponentDescriptor:
    """The descriptor rerun's own archetype would give `field` ("Points3D", "positions", "Position3D")."""
    return rr.ComponentDescriptor(f"{archetype}:{field}", archetype=f"rerun.archetypes.{archetype}",
                                  component_type=f"rerun.components.{component}")


SCALARS = archetype_field("Scalars", "scalars", "Scalar")
POSITIONS = archetype_field("Points3D", "positions", "Position3D")
BOX_CENTERS = archetype_field("Boxes3D", "centers", "Translation3D")
ARROW_ORIGINS = archetype_field("Arrows3D", "origins", "Position3D")
ARROW_VECTORS = archetype_field("Arrows3D", "vectors", "Vector3D")
STRIPS = archetype_field("LineStrips3D", "strips", "LineStrip3D")
_VEC3 = pa.list_(pa.field("item", pa.float32(), nullable=False), 3)
# A strip is a list of points none of which is null: rerun's LineStrip3D. Typed nullable, the viewer
# matches no arrow type it draws and shows no strip at all (a warning in its console, nothing else).
_STRIP = pa.list_(pa.field("item", _VEC3, nullable=False))


def send_scalars(rec, entity: str, times, values: np.ndarray) -> None:
    """values[T] or values[T, S]: S series of one entity, one send."""
    values = np.asarray(values, dtype=np.float64)
    rec.send_columns(entity, indexes=times, columns=[list_column(SCALARS, values)])


def _vec3(points: np.ndarray) -> pa.Array:
    """points[..., 3] -> arrow fixed-size lists of 3 float32 (rerun's Vec3D), flattened over the leading axes."""
    flat = np.ascontiguousarray(points, dtype=np.float32).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat), type=_VEC3)


def send_vec3(rec, entity: str, times, **columns: tuple[rr.ComponentDescriptor, np.ndarray]):
    """Each column points[T, n, 3]: n points per row."""
    rec.send_columns(entity, indexes=times,
                     columns=[Column(d, list_rows(_vec3(p), len(p))) for d, p in columns.values()])


def send_strips(rec, entity: str, times, points: np.ndarray, lengths) -> None:
    """points[T, S, 3]: per row, strips of `lengths` consecutive points (sum(lengths) = S)."""
    T, S = points.shape[:2]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    strip_offsets = (np.arange(T)[:, None] * S + starts[None, :]).reshape(-1)
    strip_offsets = np.append(strip_offsets, T * S).astype(np.int32)
    strips = pa.ListArray.from_arrays(pa.array(strip_offsets), _vec3(points), type=_STRIP)
    rec.send_columns(entity, indexes=times, columns=[Column(STRIPS, list_rows(strips, T))])
