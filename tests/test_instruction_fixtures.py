"""Forty scenes checked by eye, kept as fixtures that guard the instruction generator against regressions.

Each entry of fixtures/instruction_scenes.json stores its scene explicitly (object names and x, y in world metres;
z is half the object's height), so it does not depend on task sampling, plus the seed, level, skill, phrasing split,
target (and B / direction) and the instruction that

    make_instruction(level, skill, scene, np.random.default_rng(seed), phrasing, target, second, direction)

produced when a person looked at the scene and agreed that the instruction picks out exactly the intended target.
The test regenerates every instruction and re-checks the description it uses with the independent predicates of
test_instructions.py. Entries with a "note" are the bugs found in review, placed by hand.

To look at the scenes (top-down, left = +y on the left, back = +x at the top, target starred, B crossed), and as
the policy camera shows them (spatial words are judged on where objects appear in that image):

    .venv/bin/python tests/test_instruction_fixtures.py --render /tmp/instruction_fixtures
    .venv/bin/python tests/test_instruction_fixtures.py --policy /tmp/instruction_fixtures

When a generator change alters an instruction on purpose, check the new wording against the picture before
updating the fixture.
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from pivot_r.sim import instructions as I
from pivot_r.sim import objects as O
from pivot_r.sim.skills import DOOR_SKILLS
from test_instructions import check_claim

FIXTURES = Path(__file__).parent / "fixtures" / "instruction_scenes.json"
ENTRIES = json.loads(FIXTURES.read_text())
# What may follow a description at levels 3 and 4 (see instructions.slot_is_closed).
CLOSES = re.compile(r"(?:$|[.,;:?!]| and )")


def scene(entry):
    return [I.SceneObject(O.get(o["name"]), np.array([o["x"], o["y"], O.get(o["name"]).height / 2]))
            for o in entry["objects"]]


def regenerate(entry, objs):
    return I.make_instruction(entry["level"], entry["skill"], objs, np.random.default_rng(entry["seed"]),
                              entry["phrasing"], target=entry["target"], second=entry["second"],
                              direction=entry["direction"])


def used(entry, objs, role):
    """The expression for the target (role="target") or B (role="second") that the instruction uses: the longest
    of the object's descriptions found in the text (at levels 3-4, where the text closes it)."""
    name = entry[role]
    other = entry["second"] if role == "target" else entry["target"]
    spatial = not (role == "target" and entry["skill"] == "place")
    exprs = I.describe(entry["level"], name, objs, spatial=spatial,
                       exclude_anchor=other if entry["skill"] == "move_near" else None)
    text = entry["instruction"]
    hits = [e for e in exprs for m in re.finditer(re.escape(e.text), text, re.I)
            if entry["level"] <= 2 or CLOSES.match(text, m.end())]
    assert hits, f"no {role} description of {name!r} in {text!r}"
    return max(hits, key=lambda e: len(e.text))


def test_inventory():
    assert len(ENTRIES) == 40
    levels = [e["level"] for e in ENTRIES]
    assert set(levels) == {2, 3, 4} and sum(lv in (3, 4) for lv in levels) >= 30
    assert len({e["skill"] for e in ENTRIES}) >= 6
    assert {e["kind"] for e in ENTRIES if e["level"] == 4} >= {"spatial", "relation", "size", "size_abs", "middle",
                                                                "colour_size"}
    assert {e["kind"] for e in ENTRIES if e["level"] == 3} == {"function", "category"}
    assert {e["phrasing"] for e in ENTRIES} == set(I.PHRASINGS)
    for e in ENTRIES:
        names = [o["name"] for o in e["objects"]]
        assert len(set(names)) == len(names) and e["target"] in names and e["skill"] not in DOOR_SKILLS
        assert (e["second"] in names) == (e["skill"] == "move_near")
        # Objects stand apart on the table, as the task layout would put them.
        for i, a in enumerate(e["objects"]):
            assert 0.3 <= a["x"] <= 0.7 and abs(a["y"]) <= 0.3, a
            for b in e["objects"][i + 1:]:
                gap = np.hypot(a["x"] - b["x"], a["y"] - b["y"])
                assert gap >= O.get(a["name"]).footprint_radius + O.get(b["name"]).footprint_radius, (a, b)


@pytest.mark.parametrize("entry", ENTRIES, ids=[f"{i:02d}-L{e['level']}-{e['skill']}" for i, e in enumerate(ENTRIES)])
def test_fixture_instruction(entry):
    objs = scene(entry)
    assert regenerate(entry, objs) == entry["instruction"]
    names = [o.spec.name for o in objs]
    roles = ("target", "second") if entry["skill"] == "move_near" else ("target",)
    for role in roles:
        e = used(entry, objs, role)
        if role == "target":
            assert (e.text, e.kind) == (entry["expression"], entry["kind"])
        # The description is true of this object and of no other one in the scene.
        check_claim(e, names.index(entry[role]), objs, entry["level"], {})
    if entry["level"] >= 3:
        for o in objs:
            assert not any(I.mentions(entry["instruction"], n) for n in I.names_of(o.spec)), entry["instruction"]
    # A hand-placed regression names the phrase that must never describe its target in that scene.
    banned = re.findall(r"never '([^']+)'", entry.get("note", ""))
    texts = [x.text for x in I.describe(entry["level"], entry["target"], objs)]
    for phrase in banned:
        assert not any(phrase in x for x in texts), (phrase, texts)


# ---------------------------------------------------------------------------------------------------------------
# Looking at the fixtures

def render(out_dir: str) -> None:
    """One top-down PNG per fixture: table, objects in their colours, names and heights, instruction as title."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mp
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for i, entry in enumerate(ENTRIES):
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.add_patch(mp.Rectangle((-0.32, 0.30), 0.64, 0.40, color=(0.80, 0.72, 0.60)))
        for o in entry["objects"]:
            s = O.get(o["name"])
            u, v = -o["y"], o["x"]   # plot -y to the right so that left (+y) is on the left; back (+x) is up
            if s.shape == "box":
                hx, hy = s.half_size[:2]
                ax.add_patch(mp.Rectangle((u - hy, v - hx), 2 * hy, 2 * hx, facecolor=s.rgba[:3], edgecolor="k"))
            else:
                ax.add_patch(mp.Circle((u, v), s.half_size[0], facecolor=s.rgba[:3], edgecolor="k"))
            ax.text(u, v - 0.045, f"{s.name}\n{s.color}, h={100 * s.height:.1f}cm", ha="center", va="top", fontsize=6.5)
            marker = {entry["target"]: ("*", "gold", 14), entry.get("second"): ("P", "cyan", 10)}.get(s.name)
            if marker:
                ax.plot(u, v, marker=marker[0], markerfacecolor=marker[1], color="k", markersize=marker[2])
        ax.set_xlim(-0.34, 0.34)
        ax.set_ylim(0.28, 0.72)
        ax.set_aspect("equal")
        ax.set_xticks([-0.3, -0.15, 0, 0.15, 0.3], ["y=+0.30", "+0.15", "0", "-0.15", "y=-0.30"], fontsize=6)
        ax.set_xlabel("<- LEFT (+y)                RIGHT (-y) ->", fontsize=7)
        ax.set_ylabel("FRONT / robot (-x)  ->  BACK / far (+x)", fontsize=7)
        head = f"#{i} L{entry['level']} {entry['skill']} target={entry['target']}"
        ax.set_title(head + "\n" + "\n".join(textwrap.wrap(entry["instruction"], 70)), fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"scene_{i:02d}.png", dpi=110)
        plt.close(fig)
    print(f"wrote {len(ENTRIES)} PNGs to {out}")


def render_policy(out_dir: str) -> None:
    """One PNG per fixture: the scene in the policy camera (the light of a seen episode), instruction as title."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import pivot_r  # noqa: F401  (selects offscreen rendering before MuJoCo loads)
    from pivot_r.sim import tasks
    from pivot_r.sim.env import MiniWaveEnv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = MiniWaveEnv(image_size=224)
    for i, e in enumerate(ENTRIES):
        placements = tuple(tasks.Placement(o["name"], o["x"], o["y"], 0.0) for o in e["objects"])
        # shown as a pick scene: the view does not depend on the skill, and some fixtures pair a skill with a
        # target it cannot use (they test wording, not feasibility)
        env.reset(options={"task": tasks.Task(e["level"], "pick", e["target"], None, None, placements,
                                              e["instruction"], 0, (0.4, 0.5, 1.2), False, 0.0)})
        fig, ax = plt.subplots(figsize=(4, 4.4))
        ax.imshow(env.render_camera())
        ax.axis("off")
        ax.set_title(f"#{i} target={e['target']}\n" + "\n".join(textwrap.wrap(e["instruction"], 55)), fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"policy_{i:02d}.png", dpi=110)
        plt.close(fig)
    env.close()
    print(f"wrote {len(ENTRIES)} policy-camera PNGs to {out}")


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("--render", "--policy"):
        raise SystemExit("usage: test_instruction_fixtures.py --render|--policy OUT_DIR")
    (render if sys.argv[1] == "--render" else render_policy)(sys.argv[2])
