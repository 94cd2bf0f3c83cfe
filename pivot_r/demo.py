"""`make demo` (python -m pivot_r.demo): the project's main job, at smoke size under PIVOT_R_SMOKE=1 (what
`make demo` sets unless told otherwise) and at full size without it.

Builds a small dataset with the expert over every skill and level, prints the expert's success table,
and writes a self-contained MeshCat HTML replay of one demonstration. Later stages (training,
evaluation) join here as they are built.
"""
from __future__ import annotations

import json
import os
import time

from . import config
from .collect import collect, format_summary
from .sim.skills import LEVELS, SKILLS


def main() -> int:
    t0 = time.time()
    data_dir = config.DATA_DIR
    data_dir.mkdir(parents=True, exist_ok=True)
    name = "demo_smoke" if config.SMOKE else "demo"
    out = data_dir / f"{name}.hdf5"
    print(f"[1/2] collecting expert demonstrations -> {out}  (PIVOT_R_SMOKE={int(config.SMOKE)})")
    summary = collect(levels=LEVELS, skills=SKILLS, episodes=config.smoke_or(10, 1), seed=0, out=out,
                      workers=min(2, os.cpu_count() or 1), image_size=224)
    print(format_summary(summary))
    if summary["kept"] == 0:
        print("the expert failed every episode: no replay to write")
        return 1
    (data_dir / f"{name}_summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    print("[2/2] writing a MeshCat replay of the first demo")
    from .data import load_demo
    from .sim.env import MiniWaveEnv
    from .viz.meshcat_viewer import export_replay

    demo = load_demo(out, "demo_0")
    env = MiniWaveEnv(render_obs=False)
    table = env.model.geom("table").id  # the viewer reads colours from the model: show this demo's table
    env.model.geom_matid[table] = env.model.mat(f"table{int(demo['attrs']['table'])}").id
    html = export_replay(env.model, demo["states"], data_dir / f"{name}_replay.html", fps=10)
    print(f"replay of '{demo['attrs']['instruction']}' -> {html}  (open it in a browser, press play)")
    print(f"done in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
