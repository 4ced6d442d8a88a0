"""Shared type aliases."""

from __future__ import annotations

import os
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.floating[Any]]
"""A real array (float64 in practice)."""
ComplexArray: TypeAlias = npt.NDArray[np.inexact[Any]]
"""A complex array (complex128 in practice; real arrays are accepted where a result may be real)."""
IntArray: TypeAlias = npt.NDArray[np.int64]
PathLike: TypeAlias = str | os.PathLike[str]
