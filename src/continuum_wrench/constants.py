"""Physical constants shared by every layer (SI)."""

__all__ = ["G0", "GRAM_FORCE_N", "TWIST_MAX_PIECES"]

#: Standard gravity [m/s^2]: a gram-force is G0 * 1e-3 N.
G0 = 9.80665

#: One gram-force in newtons (the unit the bench reports forces in, as the paper does).
GRAM_FORCE_N = G0 * 1e-3

#: The most constant-strain elements per segment of the twist estimator (estimation.twist,
#: a calibration's [twist] pieces, the commands' --twist-pieces).
TWIST_MAX_PIECES = 8
