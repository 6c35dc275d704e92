"""Candidate decodings of a stream's payload: every offset, type and byte order a field may have,
and the fit of one against a polled register."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Candidate encodings of one stream field: struct character and size.
FIELD_TYPES = (("B", 1), ("b", 1), ("h", 2), ("H", 2), ("i", 4), ("I", 4), ("f", 4))


@dataclass
class Decoding:
    offset: int
    type: str
    size: int
    values: np.ndarray


def overlaps(a: Decoding, b: Decoding) -> bool:
    return a.offset < b.offset + b.size and b.offset < a.offset + a.size


def candidate_decodings(payloads: np.ndarray, byte_order: str) -> list[Decoding]:
    length = payloads.shape[1]
    found = []
    for offset in range(length):
        for kind, size in FIELD_TYPES:
            if offset + size > length:
                continue
            raw = np.ascontiguousarray(payloads[:, offset : offset + size])
            values = np.frombuffer(raw.tobytes(), dtype=np.dtype(byte_order + kind))
            if kind == "f":
                with np.errstate(invalid="ignore", over="ignore"):
                    values = values.astype(np.float64)
                if not np.all(np.isfinite(values)) or np.max(np.abs(values)) > 1e7:
                    continue
                nonzero = np.abs(values[values != 0])
                if nonzero.size and np.min(nonzero) < 1e-30:  # denormals: bytes of something else
                    continue
            else:
                values = values.astype(np.float64)
            found.append(Decoding(offset, kind, size, values))
    return found


def fit_scale(reference: np.ndarray, values: np.ndarray, affine: bool = False) -> tuple[float, float, float]:
    """(scale, offset, relative residual) of reference ~ scale * values (+ offset)."""
    if affine:
        design = np.column_stack([values, np.ones_like(values)])
        (scale, offset), *_ = np.linalg.lstsq(design, reference, rcond=None)
    else:
        denominator = float(values @ values)
        if denominator == 0:
            return 0.0, 0.0, math.inf
        scale, offset = float(values @ reference) / denominator, 0.0
    residual = reference - scale * values - offset
    spread = reference - reference.mean() if affine else reference
    norm = float(np.sqrt(np.mean(spread**2)))
    return float(scale), float(offset), float(np.sqrt(np.mean(residual**2))) / max(norm, 1e-12)


@dataclass
class Assignment:
    name: str
    candidate: Decoding
    scale: float
    unit: str | None
    residual: float
    confidence: str
    evidence: str
