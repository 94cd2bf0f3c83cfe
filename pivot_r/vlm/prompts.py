"""The paper's prompts (appendix "Prompt Details"), in this project's wording, and the text a language model
is shown in place of an image.

The paper talks to its VLM in three rounds, each a fresh prompt that carries the earlier answers:
  1. describe the scene             -> {"scene": "..."}
  2. list the actions the task needs -> {"actions": [{"action": ..., "target": ...}, ...]}
  3. choose the action to do now    -> {"do_action": {"action": ..., "target": ...}}
and has two more prompts for what it was not trained on:
  * new instruction: reword an out-of-distribution request as one of the learned skills
                                     -> {"instruction": "..."}
  * new task: compose the learned actions into a task no skill covers
                                     -> {"instruction": ..., "actions": [...], "do_action": {...}}
Every prompt has the paper's parts in the paper's order: who the robot is and what it can do, the answer's
format, the menu of actions (or skills), one worked example, then the input.

The action menu uses the paper's words (move to, clamp, unclamp, lift, screw, push / pull + direction) plus
the three MiniWave needs that the paper's menu has no word for (lower, open, close); `reply_actions.py` maps
every menu word onto the 10 primitives of `pivot_r.core.primitives`. Each builder returns the user message; a parser may
prime the assistant's answer with `PREFILL[round]`, the opening of the JSON the round asks for, which keeps a
small model inside the format.

A text-only model cannot see the image, so `describe_scene` writes what the image shows from the object list
(`info["objects"]`: perfect perception) in words of the camera's frame, and `describe_robot` says what the
robot's own state says (gripper opening, hand height, nearest object).
"""
from __future__ import annotations

import json
from typing import Sequence

import numpy as np

from pivot_r.core.primitives import Primitive
from pivot_r.sim import scene as sim_scene
from pivot_r.sim import skills as skill_registry

ROUNDS: tuple[str, ...] = ("scene", "actions", "do_action", "instruction", "new_task")

ROLE = ("You are planning for a Franka Panda robot arm that learns manipulation skills in a simulator. "
        "Help the robot by breaking the task it is given down into a short sequence of actions it can carry out.\n"
        "What the arm can do: move its gripper, turn its gripper, and clamp or unclamp the gripper's fingers. "
        "Nothing else can act: every task must be done with this one arm.")

# The paper's action words (left) and what each does; reply_actions.py maps them onto the primitives.
ACTION_MENU: dict[str, str] = {
    "move to": "bring the gripper close to an object",
    "clamp": "close the gripper on the object to hold it",
    "unclamp": "open the gripper so the object is let go",
    "lift": "raise the held object",
    "lower": "bring the held object down onto the table",
    "screw": "turn the gripper, e.g. to twist a lid open or shut",
    "push": "push the object, followed by a direction: front (away from the robot), back, left or right",
    "pull": "pull the object, followed by a direction: front (away from the robot), back, left or right",
    "open": "swing the door open (the gripper holds the door handle)",
    "close": "swing the door shut (the gripper holds the door handle)",
}
# primitive name -> the menu word used when a plan is shown back to a model
MENU_WORD: dict[str, str] = {"close to": "move to", "grasp": "clamp", "release": "unclamp", "move up": "lift",
                             "move down": "lower", "rotate": "screw", "push": "push", "pull": "pull",
                             "open": "open", "close": "close"}
# The new-task prompt's menu: the paper lets a held object be moved in a direction there ("move right").
NEW_TASK_MENU: dict[str, str] = {**ACTION_MENU, "move": "carry the held object a little way, followed by a "
                                                         "direction (front, back, left or right)"}

# The skills MiniWave teaches, as the new-instruction / new-task prompts list them (paper: "skills you have
# learned"). Titles in the paper's style; what each does comes from the skill registry.
SKILL_TITLES: dict[str, str] = {"pick": "Pick Target", "place": "Place Target", "move_near": "Move A Near B",
                                "open_door": "Open Door", "close_door": "Close Door",
                                "push_front": "Push Target Front", "push_aside": "Push Target Left Or Right",
                                "knock_over": "Knock Target Over"}

# The JSON each round answers with (JSON Schema), so the notebook and the reader agree on what "valid" means.
_ACTION_ITEM = {"type": "object", "required": ["action", "target"],
                "properties": {"action": {"type": "string"}, "target": {"type": "string"}}}
SCHEMAS: dict[str, dict] = {
    "scene": {"type": "object", "required": ["scene"], "properties": {"scene": {"type": "string"}}},
    "actions": {"type": "object", "required": ["actions"],
                "properties": {"actions": {"type": "array", "items": _ACTION_ITEM, "minItems": 1}}},
    "do_action": {"type": "object", "required": ["do_action"], "properties": {"do_action": _ACTION_ITEM}},
    "instruction": {"type": "object", "required": ["instruction"],
                    "properties": {"instruction": {"type": "string"}}},
    "new_task": {"type": "object", "required": ["instruction", "actions", "do_action"],
                 "properties": {"instruction": {"type": "string"},
                                "actions": {"type": "array", "items": _ACTION_ITEM, "minItems": 1},
                                "do_action": _ACTION_ITEM}},
}
# The opening of each answer; a parser may write it as the start of the assistant's turn.
PREFILL: dict[str, str] = {"scene": '{"scene": "', "actions": '{"actions": [{"action": "',
                           "do_action": '{"do_action": {"action": "', "instruction": '{"instruction": "',
                           "new_task": '{"instruction": "', "target": '{"target": "'}

# The worked examples use objects MiniWave does not have, so copying one never looks right by chance.
# Round 3 has two, with different robot states and different answers, so that the answer has to come from
# the state rather than from the example.
_EX_TASK = "Put the pen into the blue cup."
_EX_SCENE = "On the table there are a black pen on the left, a blue cup in the middle and a notebook on the right."
_EX_SEEN = ("On the table there are the notebook (a small white box) in the middle on the right, the pen (a small "
            "black cylinder) at the front on the left and the blue cup (a small blue cylinder) in the middle. From "
            "left to right: the pen, the blue cup, the notebook. Behind the table stands a cabinet with a door.")
_EX_ACTIONS = [{"action": "move to", "target": "the pen"}, {"action": "clamp", "target": "the pen"},
               {"action": "lift", "target": "the pen"}, {"action": "move to", "target": "the blue cup"},
               {"action": "lower", "target": "the pen"}, {"action": "unclamp", "target": "the pen"}]
_EX_TARGETS = ("pen", "blue cup", "notebook", "door", "door handle")
_EX_STATES = (("The gripper is closed on something. The hand is 4 cm above the table, 1 cm from the pen. "
               "The last action was: clamp the pen.", {"action": "lift", "target": "the pen"}),
              ("The gripper is closed on something. The hand is 20 cm above the table, 3 cm from the blue cup. "
               "The last action was: move to the blue cup.", {"action": "lower", "target": "the pen"}))


def _dump(obj, pad: str = "") -> str:
    """JSON with one line per action: readable, and shorter prompts generate faster on a CPU."""
    if isinstance(obj, list):
        return "[\n" + ",\n".join(f"{pad}  {json.dumps(x)}" for x in obj) + f"\n{pad}]"
    if isinstance(obj, dict):
        inner = pad + "  "
        return "{\n" + ",\n".join(f"{inner}{json.dumps(k)}: {_dump(v, inner) if isinstance(v, list) else json.dumps(v)}"
                                   for k, v in obj.items()) + f"\n{pad}}}"
    return json.dumps(obj)


def _menu(menu: dict[str, str]) -> str:
    return "\n".join(f"  {word}: {what}" for word, what in menu.items())


def _skills() -> str:
    return "\n".join(f"  {SKILL_TITLES.get(s.name, s.name)}: {s.does}" for s in skill_registry.REGISTRY)


def actions_text(actions: Sequence[Primitive | dict] | str | None) -> str:
    """A plan as the JSON list the prompts show (menu words, 'push left' style directions); a string (a
    model's own unparsed answer) is passed through."""
    if actions is None:
        return "[]"
    if isinstance(actions, str):
        return actions
    items = []
    for a in actions:
        if isinstance(a, Primitive):
            word = MENU_WORD[a.name] + (f" {a.direction}" if a.direction else "")
            items.append({"action": word, "target": f"the {a.target}"})
        else:
            items.append(dict(a))
    return _dump(items)


# --------------------------------------------------------------------------------------------- the prompts
def _targets(names: Sequence[str] | None) -> str:
    return "" if names is None else "\nTargets: " + ", ".join(f'"{n}"' for n in names)


def scene_prompt(task: str, observed: str | None = None) -> str:
    """Round 1: describe the scene. `observed` is the text a text-only model gets in place of the image."""
    seen = f"\nWhat the camera shows: {observed}" if observed else ""
    ex_seen = f"\nWhat the camera shows: {_EX_SEEN}" if observed else ""
    return (f"{ROLE}\n\nFirst, describe the scene the task takes place in: name every object you can see and "
            f'say where it is. Answer only with JSON: an object whose key "scene" holds your description.'
            f"\n\nExample\nTask: {_EX_TASK}{ex_seen}\nAnswer:\n{_dump({'scene': _EX_SCENE})}"
            f"\n\nNow do the same for this input.\nTask: {task}{seen}\nAnswer:")


def actions_prompt(task: str, scene: str, targets: Sequence[str] | None = None, example: bool = True) -> str:
    """Round 2: list the actions the task needs, in order. `targets`: the names a target must be one of;
    `example=False` leaves the worked example out (a very small model copies it)."""
    ex_targets = _targets(_EX_TARGETS) if targets is not None else ""
    rule = " Every target must be one of the Targets." if targets is not None else ""
    return (f"{ROLE}\n\nList, in order, every action the robot must do to complete the task. Answer only with "
            f'JSON: an object whose key "actions" holds a list with one entry per action, each entry '
            f'{{"action": ..., "target": ...}}.{rule}\n\n'
            f"Choose each action from this list:\n{_menu(ACTION_MENU)}"
            + (f"\n\nExample\nTask: {_EX_TASK}\nScene: {_EX_SCENE}{ex_targets}\nAnswer:\n"
               f"{_dump({'actions': _EX_ACTIONS})}"
               f"\n\nNow do the same for this input." if example else "\n")
            + f"\nTask: {task}\nScene: {scene}{_targets(targets)}\nAnswer:")


def do_action_prompt(task: str, scene: str, actions: Sequence[Primitive | dict] | str | None,
                     robot: str | None = None, targets: Sequence[str] | None = None, example: bool = True) -> str:
    """Round 3: the one action to do at this moment. `robot` says what the robot's state shows; it comes
    last, so consecutive calls of an episode share everything before it (a model can reuse that work)."""
    ex_targets = _targets(_EX_TARGETS) if targets is not None else ""
    rule = " The target must be one of the Targets." if targets is not None else ""
    (state1, now1), (state2, now2) = _EX_STATES
    examples = (f"\n\nExample 1\nTask: {_EX_TASK}\nScene: {_EX_SCENE}{ex_targets}\nActions: {_dump(_EX_ACTIONS)}"
                f"\nRobot: {state1}\nAnswer:\n{_dump({'do_action': now1})}"
                f"\n\nExample 2 (the same task, scene and actions, later)\nRobot: {state2}\nAnswer:\n"
                f"{_dump({'do_action': now2})}")
    return (f"{ROLE}\n\nSay which single action the robot should do at this moment, judging from the robot's "
            f'state. Give exactly one action. Answer only with JSON: an object whose key "do_action" holds '
            f'{{"action": ..., "target": ...}}.{rule}\n\n'
            f"Choose the action from this list:\n{_menu(ACTION_MENU)}"
            + (f"{examples}\n\nNow do the same for this input." if example else "\n")
            + f"\nTask: {task}\nScene: {scene}{_targets(targets)}"
            f"\nActions: {actions_text(actions)}" + (f"\nRobot: {robot}" if robot else "") + "\nAnswer:")


def new_instruction_prompt(task: str, scene: str | None = None) -> str:
    """Out-of-distribution request -> one instruction for a learned skill (paper, "new instructions")."""
    seen = f"\nScene: {scene}" if scene else ""
    example = {"instruction": "Pick up the cup"}
    return (f"{ROLE}\n\nThe request below may not say directly what to do. Turn it into one plain instruction "
            f"that uses one of the skills the robot has learned.\nAnswer only with JSON in this format:\n"
            f"{_dump({'instruction': 'the instruction for the robot'})}\n\n"
            f"The skills the robot has learned:\n{_skills()}"
            f"\n\nExample\nTask: I am thirsty and the cup is too far away for me to reach.\nAnswer:\n{_dump(example)}"
            f"\n\nNow do the same for this input.\nTask: {task}{seen}\nAnswer:")


def new_task_prompt(task: str, scene: str | None = None) -> str:
    """A task no single skill covers -> an instruction, its actions and the first one (paper, "new tasks")."""
    seen = f"\nScene: {scene}" if scene else ""
    fmt = {"instruction": "the instruction for the robot",
           "actions": [{"action": "an action from the list", "target": "the object it acts on"}],
           "do_action": {"action": "the action to do first", "target": "the object it acts on"}}
    example = {"instruction": "Pick up the pen and move it left",
               "actions": [{"action": "move to", "target": "the pen"}, {"action": "clamp", "target": "the pen"},
                           {"action": "lift", "target": "the pen"}, {"action": "move left", "target": "the pen"},
                           {"action": "lower", "target": "the pen"}, {"action": "unclamp", "target": "the pen"}],
               "do_action": {"action": "move to", "target": "the pen"}}
    return (f"{ROLE}\n\nComplete the task below by combining the skills and actions the robot has learned, even "
            f"though no single skill does it.\nAnswer only with JSON in this format:\n{_dump(fmt)}\n\n"
            f"The skills the robot has learned:\n{_skills()}\n\n"
            f"Choose each action from this list:\n{_menu(NEW_TASK_MENU)}"
            f"\n\nExample\nTask: I am sitting on your left, could you hand me the pen?\nAnswer:\n{_dump(example)}"
            f"\n\nNow do the same for this input.\nTask: {task}{seen}\nAnswer:")


def target_prompt(instruction: str, scene: str, names: Sequence[str]) -> str:
    """Which object does the instruction mean? (`resolve_target`; not one of the paper's rounds.)"""
    choices = ", ".join(f'"{n}"' for n in names)
    return (f"{ROLE}\n\nWhich object does the instruction ask the robot to act on first? Answer with one name "
            f'from this list: {choices}, or "none" if the instruction means none of them.\n'
            f"Answer only with JSON in this format:\n{_dump({'target': 'one name from the list'})}"
            f"\n\nExample\nInstruction: Put the pen into the blue cup.\nObjects: \"pen\", \"blue cup\", \"notebook\""
            f"\nAnswer:\n{_dump({'target': 'pen'})}"
            f"\n\nNow do the same for this input.\nInstruction: {instruction}\nScene: {scene}\nObjects: {choices}"
            f"\nAnswer:")


# ------------------------------------------------------------------------------------- what a model is told
# policy_view (up, left) in metres at the look-at point: the workspace spans about +-0.15 up and +-0.24 left,
# so a third of each span reads as "middle".
SIDE_M, DEPTH_M = 0.08, 0.05


def where(position: Sequence[float]) -> str:
    """Where a world point appears in the policy image, in words: 'at the back on the left', 'in the middle'."""
    up, left = sim_scene.policy_view(position)
    depth = "at the back" if up > DEPTH_M else ("at the front" if up < -DEPTH_M else "")
    side = "on the left" if left > SIDE_M else ("on the right" if left < -SIDE_M else "")
    if depth and side:
        return f"{depth} {side}"
    if depth:
        return f"{depth} in the middle"
    return f"in the middle {side}".strip() if side else "in the middle"


def _object_phrase(o: dict) -> str:
    return f"the {o['name']} (a {o.get('size', '')} {o.get('color', '')} {o.get('shape', '')})".replace("  ", " ")


def describe_scene(objects: Sequence[dict]) -> str:
    """What the policy image shows, from the object list: each object with its looks and where it stands
    (front = near the robot, back = far, left/right = the robot's), then the left-to-right order."""
    objects = list(objects)
    if not objects:
        return "The table is empty. Behind it stands a cabinet with a door."
    parts = [f"{_object_phrase(o)} {where(o['position'])}" for o in objects]
    listed = parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]
    text = f"On the table there {'is' if len(parts) == 1 else 'are'} {listed}."
    if len(objects) > 1:
        order = sorted(objects, key=lambda o: -float(sim_scene.policy_view(o["position"])[1]))
        text += " From left to right: " + ", ".join(f"the {o['name']}" for o in order) + "."
    return text + " Behind the table stands a cabinet with a door."


GRIPPER_OPEN = 0.9        # opening fraction above which the fingers are (nearly) fully open


def describe_robot(state: np.ndarray | None, objects: Sequence[dict], last: Primitive | None = None) -> str:
    """What the robot's state says, in words: gripper open or closed, hand height and nearest object.
    `last` is the parser's own previous answer (its history), not the simulator's progress."""
    if state is None:
        return "unknown"
    s = np.asarray(state, float).ravel()
    if s.size < 7 or not np.all(np.isfinite(s[:7])):
        return "unknown"
    grip = "open" if s[6] >= GRIPPER_OPEN else "closed on something" if s[6] > 0.05 else "closed"
    text = f"The gripper is {grip}. The hand is {100 * s[2]:.0f} cm above the table"
    if objects:
        d = [float(np.linalg.norm(np.asarray(o["position"], float) - s[:3])) for o in objects]
        i = int(np.argmin(d))
        text += f", {100 * d[i]:.0f} cm from the {objects[i]['name']} (the nearest object)"
    text += "."
    if last is not None:
        text += f" The last action was: {MENU_WORD[last.name]}{' ' + last.direction if last.direction else ''} " \
                f"the {last.target}."
    return text
