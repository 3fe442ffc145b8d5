"""The search space of the gains: the digit encoding of eq. (11) and its box bounds.

Every optimiser searches the box ``[lower, upper]`` of ``EncodingConfig``; the digit-graph
ones (ACA, GA on digits) also decode digits with ``decode_digits``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from wfjax.checks import choice, fail, integer

ENCODING_PRESETS = {"reported": (-1, -1, -1), "eq11": (0, 0, 0)}


@dataclass(frozen=True)
class EncodingConfig:
    """Digit encoding of the gains, eq. (11): ``gain = sum_k digit_k 10^(e - k)``.

    ``preset="reported"`` (default) puts the first digit at 10^-1, the form of every gain
    the paper reports (0.y1y2y3y4y5); ``preset="eq11"`` is eq. (11) as printed (10^0,
    range 0..9.9999); ``preset="custom"`` takes ``leading_exponent`` (Kp, Ki, Kd).
    """

    preset: str = "reported"
    digits: int = 5
    leading_exponent: tuple | None = None

    def __post_init__(self):
        choice("encoding.preset", self.preset, (*ENCODING_PRESETS, "custom"))
        integer("encoding.digits", self.digits, 1, 9)
        if self.preset == "custom":
            le = self.leading_exponent
            if (
                not isinstance(le, (list, tuple))
                or len(le) != 3
                or not all(
                    isinstance(e, (int, np.integer)) and not isinstance(e, bool) and -9 <= e <= 9 for e in le
                )
            ):
                fail(
                    "encoding.leading_exponent", le, "three integers in [-9, 9] when encoding.preset='custom'"
                )
            object.__setattr__(self, "leading_exponent", tuple(int(e) for e in le))
        else:
            preset_le = ENCODING_PRESETS[self.preset]
            le = self.leading_exponent
            if le is not None and (not isinstance(le, (list, tuple)) or tuple(le) != preset_le):
                fail(
                    "encoding.leading_exponent",
                    self.leading_exponent,
                    f"{preset_le} for encoding.preset={self.preset!r} (or use preset='custom')",
                )
            object.__setattr__(self, "leading_exponent", preset_le)

    @property
    def place_values(self) -> np.ndarray:
        """(3, digits) value of one unit of each digit of each gain."""
        k = np.arange(self.digits)
        return 10.0 ** (np.asarray(self.leading_exponent)[:, None] - k[None, :])

    @property
    def upper(self) -> np.ndarray:
        """(3,) largest gain each encoding can express (all nines)."""
        return 9.0 * self.place_values.sum(axis=1)

    @property
    def lower(self) -> np.ndarray:
        """(3,) smallest gain (all zeros)."""
        return np.zeros(3)


def decode_digits(digits: jax.Array, place_values: np.ndarray) -> jax.Array:
    """Eq. (11): (N, 3 * D) digits 0..9 -> (N, 3) gains, ``gain = sum_k digit_k 10^(e - k)``.

    Args:
        digits: (N, 3 * D) integers, layer order Kp's D digits, then Ki's, then Kd's.
        place_values: (3, D) value of one unit of each digit.
    """
    n = digits.shape[0]
    grouped = digits.reshape(n, 3, place_values.shape[1]).astype(jnp.float32)
    return jnp.sum(grouped * jnp.asarray(place_values, jnp.float32), axis=-1)
