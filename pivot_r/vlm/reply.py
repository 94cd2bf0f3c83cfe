"""Reading what a language model answers: any string in, a validated `Primitive` (or a reason) out.

One reader per dialogue round: the scene (`read_text`), the plan (`read_actions`), the action to do now
(`read_do_action`), a target (`read_target`) and the new-task prompt (`read_new_task`). None of them raises:
every reply becomes either a `Primitive` whose target is one of the scene's objects (or the door / door
handle), or a reason string that the parser counts as a failure (the previous primitive is then kept,
`base.PrimitiveParser`).

Steps, one module each: find the JSON and the key the round asked for, under any of its aliases and at any
depth (`reply_json.py`) -> read the action words (`reply_actions.py`) -> match the target against the
scene's objects (`reply_targets.py`). When no JSON holds a usable answer, `"action": ..., "target": ...`
fields and finally plain sentences ("Clamp the apple.") are read from the text.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Sequence

from pivot_r.core import primitives as prims
from pivot_r.core.primitives import DIRECTIONAL, Primitive
from pivot_r.vlm.reply_actions import plain_words, read_action, split_direction
from pivot_r.vlm.reply_json import MAX_DEPTH, as_text, clip, find_key, load_json, norm_key, strings
from pivot_r.vlm.reply_targets import DOOR, match_target

# Keys a round's answer may sit under (compared lower-case, letters only).
KEYS: dict[str, frozenset] = {
    "do_action": frozenset({"doaction", "currentaction", "actionnow", "nextaction", "actiontodo", "do",
                            "nowaction", "currentstep", "nextstep", "thisaction"}),
    "actions": frozenset({"actions", "plan", "steps", "actionlist", "actionsequence", "sequence"}),
    "scene": frozenset({"scene", "scenedescription", "description", "output"}),
    "instruction": frozenset({"instruction", "newinstruction", "command", "task"}),
    "target": frozenset({"target", "object", "targetobject", "answer", "name", "item"}),
    "action": frozenset({"action", "actionname", "verb", "primitive", "name", "act", "type"}),
    "item_target": frozenset({"target", "object", "targetobject", "on", "obj", "item"}),
    "direction": frozenset({"direction", "dir", "towards", "toward", "way"}),
}


@dataclass(frozen=True)
class Reply:
    """One reply read as a primitive: `primitive` is set, or `reason` says why the reply was unusable."""
    primitive: Primitive | None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.primitive is not None


@dataclass(frozen=True)
class Actions:
    """A reply read as a plan: the usable actions in order and what was wrong with the others."""
    primitives: tuple[Primitive, ...]
    problems: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return bool(self.primitives)

    @property
    def reason(self) -> str:
        return "" if self.ok else "; ".join(self.problems) or "no actions in the reply"


@dataclass(frozen=True)
class NewTask:
    """A new-task reply: the reworded instruction, its actions and the one to do first."""
    instruction: str | None
    actions: tuple[Primitive, ...]
    do_action: Primitive | None
    problems: tuple[str, ...] = ()


# --------------------------------------------------------------------------------------- one action, a plan
def _field(item: dict, aliases: frozenset) -> Any:
    for k, v in item.items():
        if norm_key(k) in aliases:
            return v
    return None


def to_primitive(item: Any, objects: Sequence[Any], default_target: str | None = None) -> Primitive | str:
    """One action as a model wrote it (a dict {action, target[, direction]}, a sentence, or [action, target])
    -> a validated Primitive, or the reason it is not one."""
    direction_text, outer_target = None, None
    for _ in range(MAX_DEPTH):                               # {"action": {"name": ..., "target": ...}}
        if not (isinstance(item, dict) and isinstance(_field(item, KEYS["action"]), dict)):
            break
        outer_target = _field(item, KEYS["item_target"]) or outer_target
        item = _field(item, KEYS["action"])
    if isinstance(item, dict):
        action, target = _field(item, KEYS["action"]), _field(item, KEYS["item_target"]) or outer_target
        direction_text = _field(item, KEYS["direction"])
        if action is None and len(item) == 1:                # {"clamp": "the apple"}
            action, target = next(iter(item.items()))
    elif isinstance(item, (list, tuple)) and 1 <= len(item) <= 3 and all(isinstance(x, str) for x in item):
        action, target = item[0], (item[1] if len(item) > 1 else None)
    elif isinstance(item, str):
        action, target = item, None
    else:
        return f"an action must be an object with 'action' and 'target', not {type(item).__name__}"
    if not isinstance(action, str) or not action.strip():
        return "the action has no action name"
    verb = read_action(action)
    if verb is None:
        return f"unknown action {action[:40]!r} (actions: {', '.join(prims.NAMES)} and their synonyms)"
    name, direction, rest = verb
    target_text = target if isinstance(target, str) and target.strip() else rest
    if name in DIRECTIONAL and direction is None:
        for text in (direction_text, target_text):
            if isinstance(text, str) and (direction := split_direction(plain_words(text))[0]):
                break
    if name in DIRECTIONAL and isinstance(target_text, str):
        target_text = split_direction(plain_words(target_text))[1]
    if name in ("move up", "move down") and isinstance(target_text, str):   # "lift it up"
        target_text = re.sub(r"\b(?:up|down|upwards?|downwards?|please)\b", " ", plain_words(target_text))
    if name in ("open", "close") and not str(target_text or "").strip():
        target_text = DOOR                                   # "open" alone: the door is all MiniWave opens
    found, reason = match_target(target_text or "", objects, default_target)
    if found is None:
        return reason
    return Primitive(name, found, direction if name in DIRECTIONAL else None)


_FIELDS = re.compile(r"""action["']?\s*[:=]\s*["']?([A-Za-z][A-Za-z _\-]{0,40}?)["']?\s*[,;\n}]\s*"""
                     r"""["']?(?:target|object)["']?\s*[:=]\s*["']?([A-Za-z][A-Za-z0-9 '\-]{0,60}?)["']?"""
                     r"""\s*(?:[,;\n}\]]|$)""")


def _field_items(text: str) -> list[dict]:
    """`action: clamp, target: the apple` pairs written outside any JSON the decoder could read."""
    return [{"action": a, "target": t} for a, t in _FIELDS.findall(text)[:32]]


def _sentences(text: str) -> list[str]:
    parts = re.split(r"[\n.;!?]+", text)
    return [p.strip() for p in parts if p.strip()][:40]


def read_do_action(reply: Any, objects: Sequence[Any], default_target: str | None = None) -> Reply:
    """Round 3's answer (`{"do_action": {"action", "target"}}`) as a primitive, or why it is unusable."""
    text, why = as_text(reply)
    if why:
        return Reply(None, why)
    data = load_json(text)
    items: list[Any] = []
    if data is not None:
        found, value = find_key(data, KEYS["do_action"])
        if found:
            items.append(value)
        elif isinstance(data, dict):
            items.append(data)                               # {"action": ..., "target": ...} without its key
        elif isinstance(data, list) and data:
            items.append(data[0])                            # a plan instead of one action: its first step
    items += _field_items(text) + _sentences(text)
    reasons = []
    for item in items:
        got = to_primitive(item, objects, default_target)
        if isinstance(got, Primitive):
            return Reply(got)
        reasons.append(got)
    return Reply(None, reasons[0] if reasons else "the reply is empty")


def read_actions(reply: Any, objects: Sequence[Any]) -> Actions:
    """Round 2's answer (`{"actions": [...]}`) as a plan. A step that says 'it' acts on the step before's target."""
    text, why = as_text(reply)
    if why:
        return Actions((), (why,))
    data = load_json(text)
    steps: list[Any] = []
    if data is not None:
        found, value = find_key(data, KEYS["actions"])
        steps = value if found and isinstance(value, list) else data if isinstance(data, list) else \
            [value] if found and isinstance(value, (dict, str)) else []
    fields = _field_items(text)
    prose = not steps and not fields
    if not steps:
        steps = fields or _sentences(text)
    plan, problems = [], []
    for i, step in enumerate(steps[:32]):
        got = to_primitive(step, objects, plan[-1].target if plan else None)
        if isinstance(got, Primitive):
            plan.append(got)
        elif not prose:                                       # prose lines that are no action are not problems
            problems.append(f"step {i + 1}: {got}")
    if not plan and not problems:
        problems.append("no actions in the reply")
    return Actions(tuple(plan), tuple(problems))


def read_text(reply: Any, key: str) -> str | None:
    """A free-text field (`scene`, `instruction`): from the JSON, else the prose itself, else None."""
    text = clip(reply)
    data = load_json(text)
    if data is not None:
        found, value = find_key(data, KEYS[key])
        if found and isinstance(value, str) and value.strip():
            return re.sub(r"\s+", " ", value).strip()[:600]
        if not found:                                          # JSON under another key: its strings
            said = " ".join(v.strip() for v in strings(data) if v.strip())
            if re.search(r"[A-Za-z]{2}", said):
                return re.sub(r"\s+", " ", said)[:600]
    prose = re.sub(r"```[A-Za-z]*|[{}\[\]\"]", " ", text)
    prose = re.sub(rf"^\s*(?:{key}|output|answer)\s*:\s*", "", prose.strip(), flags=re.I)
    prose = re.sub(r"\s+", " ", prose).strip()
    return prose[:600] if re.search(r"[A-Za-z]{2}", prose) else None


def read_target(reply: Any, objects: Sequence[Any]) -> tuple[str | None, str]:
    """The object a `target_prompt` reply names: (name, "") or (None, reason), 'none' included."""
    text, why = as_text(reply)
    if why:
        return None, why
    data = load_json(text)
    said: Any = None
    if data is not None:
        found, value = find_key(data, KEYS["target"])
        said = value if found else None
    if not isinstance(said, str):
        said = re.sub(r"```[A-Za-z]*|[{}\[\]\"]|\btarget\s*:", " ", text)
    return match_target(said, objects)


def read_new_task(reply: Any, objects: Sequence[Any]) -> NewTask:
    """The new-task prompt's answer: instruction, actions, do_action (the first action when it is missing)."""
    text, why = as_text(reply)
    if why:
        return NewTask(None, (), None, (why,))
    instruction = read_text(text, "instruction") if load_json(text) is not None else None
    actions = read_actions(text, objects)
    problems = list(actions.problems)
    now = read_do_action(text, objects) if find_key(load_json(text), KEYS["do_action"])[0] else None
    do_action = now.primitive if now is not None and now.ok else None
    if do_action is None and actions.primitives:
        do_action = actions.primitives[0]
        problems.append("no usable do_action: the first action is taken")
    return NewTask(instruction, actions.primitives, do_action, tuple(problems))
