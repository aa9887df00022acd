"""The offline solve's readable report."""

from __future__ import annotations

from uscal.daemon.calibration import Calibration


def report(cal: Calibration) -> str:
    d = cal.to_dict()
    lines = [
        f"model        {cal.model} ({cal.model_reason})",
        f"pairs        {cal.n}",
        f"CR           {cal.cr_mm:.3f} mm   TRE {cal.tre_mm:.3f} mm",
    ]
    if cal.loo_tre_mm is not None:
        lines.append(f"leave-one-out CR {cal.loo_cr_mm:.3f} mm   TRE {cal.loo_tre_mm:.3f} mm")
    else:
        lines.append("leave-one-out  not possible with 3 pairs")
    lines += [
        f"mm/px        u {d['mm_per_px'][0]:.4f}   v {d['mm_per_px'][1]:.4f}",
        f"axis angle   {d['axis_angle_deg']:.2f} deg   "
        f"normal {[round(v, 4) for v in d['plane_normal_probe']]}",
        f"condition    {cal.condition:.2f}   spread {cal.spread:.3f}",
        "T_probe_from_image",
        *("  " + "  ".join(f"{v:10.4f}" for v in row) for row in d["T_probe_from_image"]),
        "residuals (mm): " + " ".join(f"{r:.2f}" for r in cal.residuals_mm),
        "outliers: " + (", ".join(f"row {i}" for i in cal.outliers) or "none"),
    ]
    if cal.uncertainty95_mm:
        lines.append(
            "95% uncertainty (mm): "
            + ", ".join(f"{k} {v:.2f}" for k, v in cal.uncertainty95_mm.items())
        )
    return "\n".join(lines)
