"""The level-2 track stream of ``lbl map --tracks`` / ``lbl localise`` as Parquet.

One row per track and output stamp: ``t_ns, id, kind, subtype, belief, x, y, cov`` with the
vertices in the vehicle frame VRF of that stamp (``x``, ``y``: list<double> metres; ``cov``:
list<double>, 4 values per vertex, m², row-major). Written in row groups as the drive is
processed, so memory stays bounded; the file appears under its name only when complete.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, ExitStack
from pathlib import Path
from types import TracebackType

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from formats.io import atomic_path
from lbl.landmarks import Kind, LandmarkTable

SCHEMA = pa.schema(
    [
        ("t_ns", pa.int64()),
        ("id", pa.int64()),
        ("kind", pa.string()),
        ("subtype", pa.string()),
        ("belief", pa.float64()),
        ("x", pa.list_(pa.float64())),
        ("y", pa.list_(pa.float64())),
        ("cov", pa.list_(pa.float64())),
    ]
)


class TrackStreamWriter(AbstractContextManager["TrackStreamWriter"]):
    """Append level-2 snapshots to a Parquet file; use as a context manager.

    Args:
        path: the output ``.parquet`` file.
        metadata: key/value strings stored in the file's schema metadata (config hash, seed, …).
        rows_per_group: buffered rows before a row group is written.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        metadata: dict[str, str] | None = None,
        rows_per_group: int = 50_000,
    ) -> None:
        self._stack = ExitStack()
        tmp = self._stack.enter_context(atomic_path(path))
        schema = SCHEMA.with_metadata({k.encode(): v.encode() for k, v in (metadata or {}).items()})
        self._writer = pq.ParquetWriter(str(tmp), schema)
        self._buffer: list[pa.RecordBatch] = []
        self._rows = 0
        self._per_group = rows_per_group

    def add(self, t_ns: int, tables: dict[Kind, LandmarkTable]) -> None:
        """Append the tracks of one output stamp."""
        for table in tables.values():
            if len(table) == 0:
                continue
            off = table.offsets
            batch = pa.RecordBatch.from_arrays(
                [
                    pa.array(np.full(len(table), t_ns, dtype=np.int64)),
                    pa.array(table.ids),
                    pa.array([table.kind.value] * len(table)),
                    pa.array(table.subtype.astype(str)),
                    pa.array(table.belief),
                    pa.ListArray.from_arrays(
                        pa.array(off.astype(np.int32)), pa.array(table.xy[:, 0])
                    ),
                    pa.ListArray.from_arrays(
                        pa.array(off.astype(np.int32)), pa.array(table.xy[:, 1])
                    ),
                    pa.ListArray.from_arrays(
                        pa.array((off * 4).astype(np.int32)), pa.array(table.cov.reshape(-1))
                    ),
                ],
                schema=SCHEMA,
            )
            self._buffer.append(batch)
            self._rows += len(table)
        if self._rows >= self._per_group:
            self._flush()

    def _flush(self) -> None:
        if self._buffer:
            self._writer.write_table(pa.Table.from_batches(self._buffer, schema=SCHEMA))
        self._buffer, self._rows = [], 0

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool | None:
        try:
            if exc_type is None:
                self._flush()
            self._writer.close()
        finally:
            self._stack.__exit__(exc_type, exc, tb)
        return None


def read_track_stream(path: Path | str) -> pa.Table:
    """Read a track stream back as a pyarrow table (schema :data:`SCHEMA`)."""
    return pq.read_table(str(path))
