"""`python -m pivot_r.experiments.rsc_frames`: RSC and completion frames counted per primitive of real demos."""
import json

from pivot_r.dataset import waypoints as wp
from pivot_r.dataset.hdf5 import _names, _open, read_demo
from pivot_r.experiments import rsc_frames


def test_counts_add_up_to_the_labelled_frames(small_dataset, tmp_path):
    out = tmp_path / "rsc.json"
    assert rsc_frames.main(["--dataset", str(small_dataset), "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    rsc = pac = executed = 0
    with _open(small_dataset) as (f, info):
        for name in _names(info, None):
            d = read_demo(small_dataset, f, name, info)
            rsc += int((wp.rsc_frames(d["obs/state"], info.dt, info.thresholds) < d["T"]).sum())
            pac += len(wp.pac_frames(d["primitive"]))
            executed += len(set(d["primitive"].tolist()))
    totals = report["totals"]
    assert (totals["rsc"], totals["pac"], totals["primitives"]) == (rsc, pac, executed) and report["demos"] > 0
    assert pac == executed   # one completion frame per executed primitive
    assert all(0 <= r["rsc_only"] <= r["rsc"] and 0 <= r["share_without_rsc"] <= 1
               for r in report["per_primitive"].values())
    assert report["command"].startswith("python -m pivot_r.experiments.rsc_frames")
