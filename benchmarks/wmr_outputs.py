"""Save a fixed set of loops' outputs by label (npz), to compare two trees bit for bit.

Run in each tree, then compare the two files::

    PYTHONPATH=<tree> python benchmarks/wmr_outputs.py out.npz
"""

import sys
import warnings

import numpy as np

import nhcontrol

warnings.simplefilter("ignore")
CASES = [("circle", "state", {}), ("circle", "hgo", {}), ("posture", "ehgo", {}),
         ("circle", "sta", {}), ("circle", "ekf", {}), ("circle", "odometry", {}),
         ("circle", "hgo", dict(sample_time=1e-3)),
         ("circle", "state", dict(system="inertial_ddr")),
         ("posture", "hgo", dict(system="inertial_ddr")),
         ("circle", "state", dict(controller="backstepping"))]


def main(path: str) -> None:
    out = {}
    for ref, est, kw in CASES:
        key = f"{ref}-{est}-" + "-".join(f"{k}={v}" for k, v in kw.items())
        r = nhcontrol.simulate(ref, estimator=est, t_final=3.0, **kw)
        for lab, row in zip(r.output_labels, r.outputs):
            out[key + "|" + lab] = row
    for tag, kw in (("mc", {}), ("mcd", dict(system="inertial_ddr"))):
        mc = nhcontrol.montecarlo(4, t_final=3.0, progress=False, **kw)
        for k, v in mc.table.items():
            out[f"{tag}|{k}"] = np.asarray(v)
    np.savez(path, **out)
    print(len(out), "arrays written to", path)


if __name__ == "__main__":
    main(sys.argv[1])
