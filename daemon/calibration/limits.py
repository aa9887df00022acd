"""The configured quality limits that decide between publishing and refusing a calibration."""

from __future__ import annotations

from collections.abc import Sequence

from uscal.daemon.calibration.solve import Calibration
from uscal.daemon.config import QualityConfig


def quality_problems(
    cal: Calibration, limits: QualityConfig, pair_ids: Sequence[int] | None = None
) -> list[str]:
    """Every configured limit the calibration breaks, each with what to do; [] means publish.

    Outliers are named by `pair_ids` (the store's, as the console lists them) where given,
    else by row number.
    """
    problems: list[str] = []
    if cal.outliers:
        what = "pairs" if pair_ids is not None else "points"
        ids = ", ".join(str(pair_ids[i] if pair_ids is not None else i) for i in cal.outliers)
        worst = (
            ", ".join(f"{cal.loo_residuals_mm[i]:.2f}" for i in cal.outliers)
            if cal.loo_residuals_mm is not None
            else "?"
        )
        problems.append(f"{what} {ids} are outliers (leave-one-out {worst} mm): retake them")
    if cal.tre_mm > limits.max_tre_mm:
        problems.append(
            f"TRE {cal.tre_mm:.2f} mm exceeds {limits.max_tre_mm} mm: check the needle and "
            "marker, then recalibrate"
        )
    loo = cal.loo_tre_mm
    if loo is None:
        problems.append("only 3 pairs: no leave-one-out check possible; capture more points")
    elif loo > limits.max_loo_tre_mm:
        problems.append(
            f"leave-one-out TRE {loo:.2f} mm exceeds {limits.max_loo_tre_mm} mm: "
            "capture more points spread over the image"
        )
    if cal.spread < limits.min_spread:
        problems.append(
            f"points too close to a line (spread {cal.spread:.2f} < {limits.min_spread}): "
            "add points near the image corners"
        )
    return problems
