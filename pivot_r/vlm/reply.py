"""Reading what a language model answers: any string in, a validated `Primitive` (or a reason) out.

Models wrap their JSON in code fences and chatter, use single quotes, leave trailing commas, drop the
colon after a key (the paper's own format has `"do_action" {`), forget keys, and name actions in their own
words. The reader copes with all of that and never raises: every reply becomes either a `Primitive` whose
target is one of the scene's objects (or the door / door handle), or a reason string that the parser counts
as a failure (the previous primitive is then kept, `base.PrimitiveParser`).

Steps: find the JSON (fenced blocks first, then the whole text; missing colons and braces put back;
`json-repair` for the rest) -> find the key the round asked for, under any of its aliases and at any depth
-> read the action words (`pivot_r.primitives` synonyms plus `EXTRA_SYNONYMS` below; "move left" is a push
to the left, as in the paper's new-task example) -> match the target against the scene's objects (exact name,
then name words, catalogue synonyms, colour, shape and category, then near-miss spelling). When no JSON
holds a usable answer, `"action": ..., "target": ...` fields and finally plain sentences ("Clamp the apple.")
are read from the text.
"""
from __future__ import annotations

import difflib
import functools
import json
import re
from dataclasses import dataclass
from typing import Any, Sequence

import json_repair

from .. import primitives as prims
from ..primitives import DIRECTIONAL, DIRECTIONS, Primitive
from ..sim import objects as catalog

MAX_CHARS = 8000           # longer replies are cut: the reader's time stays bounded whatever a model writes
MAX_DEPTH = 8              # how deep keys are looked for in nested JSON
DOOR, HANDLE = "door", "door handle"

# Action words models use that `pivot_r.primitives.SYNONYMS` lacks (the paper's menu has "screw"; phrases
# about the gripper itself must not read as the door primitives "open"/"close").
EXTRA_SYNONYMS: dict[str, str] = {
    "screw": "rotate", "unscrew": "rotate", "rotate gripper": "rotate", "turn gripper": "rotate",
    "close gripper": "grasp", "close the gripper": "grasp", "close the gripper on": "grasp",
    "open gripper": "release", "open the gripper": "release", "release gripper": "release",
    "pick": "grasp", "take": "grasp", "catch": "grasp", "clasp": "grasp", "clench": "grasp",
    "place": "move down", "put": "move down", "put it down": "move down", "lower down": "move down",
    "move downward": "move down", "move downwards": "move down", "go down": "move down", "descend": "move down",
    "move upward": "move up", "move upwards": "move up", "go up": "move up", "raise up": "move up",
    "elevate": "move up",
    "move closer to": "close to", "move near": "close to", "move over to": "close to", "get close to": "close to",
    "go near": "close to", "go close to": "close to", "come close to": "close to", "navigate to": "close to",
    "approach to": "close to", "move gripper to": "close to", "move the gripper to": "close to",
    "unclasp": "release", "open fingers": "release", "open the fingers": "release",
    "slide": "push", "press": "push", "swing open": "open", "swing shut": "close", "swing closed": "close",
}
DIRECTION_WORDS: dict[str, str] = {**{d: d for d in DIRECTIONS}, **prims.DIRECTION_SYNONYMS,
                                   "away": "front", "ahead": "front", "forwards": "front", "behind": "back",
                                   "anticlockwise": "counterclockwise", "counter clockwise": "counterclockwise",
                                   "anti clockwise": "counterclockwise", "toward me": "back", "towards me": "back",
                                   "toward you": "back", "towards you": "back", "toward the robot": "back",
                                   "towards the robot": "back"}
_DIRECTION_RE = re.compile(r"\b(?:to the |towards? the |to )?(" + "|".join(
    sorted((re.escape(w) for w in DIRECTION_WORDS), key=len, reverse=True)) + r")\b")
# "move left the cup", "move it to the right": carrying/pushing sideways is the push primitive (paper)
_MOVE_DIRECTION = re.compile(r"^(?:move|shift|carry|bring|slide|take)\s+(?:it\s+|the object\s+)?"
                             r"(?:to the\s+|towards? the\s+)?"
                             r"(left|right|front|back|forward|forwards|backward|backwards|away|ahead)\b(.*)$")
_FILLER = re.compile(r"^(?:(?:step\s*)?\d+\s*|then |now |next |first |finally |i will |i would |we should |"
                     r"the robot should |robot should |should |please |action |to )+")
# Target words that name no object: the gripper, "it", "the object". They take the caller's default target.
GENERIC = frozenset({"it", "object", "item", "thing", "target", "target object", "gripper", "robot", "arm", "hand",
                     "fingers", "robot arm", "robotic arm", "held object", "object in hand", "same object", "one"})
NONE_WORDS = frozenset({"none", "nothing", "no object", "null", "n a", "na", "unknown", "no match", "no target"})
SHAPE_WORDS: dict[str, frozenset] = {
    "sphere": frozenset({"sphere", "spherical", "ball", "round", "orb"}),
    "cylinder": frozenset({"cylinder", "cylindrical", "tube", "can", "bottle", "tub"}),
    "box": frozenset({"box", "cube", "block", "rectangular", "rectangle", "square", "carton"}),
}
COLOURS = frozenset({o.color for o in catalog.CATALOG} | {"black", "brown", "grey", "gray", "silver", "gold",
                                                          "beige", "violet", "cyan", "magenta"})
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


# ----------------------------------------------------------------------------------------------- the JSON
_MISSING_COLON = re.compile(r"""(["'][A-Za-z_ ]{1,40}["'])\s*(?=[\[{])""")   # '"do_action" {' -> '"do_action": {'
_LEADING_KEY = re.compile(r"""["'][A-Za-z_][A-Za-z_ ]{0,40}["']\s*:""")   # quoted: prose "Sure: {...}" is no key
_FENCE = re.compile(r"```[A-Za-z]*[ \t]*\n?(.*?)(?:```|\Z)", re.S)


def _text(reply: Any) -> str:
    text = reply if isinstance(reply, str) else ("" if reply is None else str(reply))
    return text[:MAX_CHARS]


def _decode(chunk: str) -> Any:
    """Strict JSON first (fast, exact), then json-repair; None when neither finds an object or list."""
    try:
        value, _ = json.JSONDecoder().raw_decode(chunk)
        if isinstance(value, (dict, list)) and value:
            return value
    except (ValueError, RecursionError):
        pass
    try:
        value = json_repair.loads(chunk)
    except Exception:  # json-repair is a heuristic parser: deep nesting raises RecursionError, for one
        return None
    return value if isinstance(value, (dict, list)) and value else None


def _chunks(text: str) -> list[str]:
    """Where JSON may be: each fenced block, then the whole text; each from its first key, brace or bracket."""
    out = []
    for chunk in [*_FENCE.findall(text), text]:
        chunk = _MISSING_COLON.sub(r"\1: ", chunk.replace('"""', "").replace("'''", ""))
        brace = min((i for i in (chunk.find("{"), chunk.find("[")) if i >= 0), default=-1)
        key = _LEADING_KEY.search(chunk)
        if key and (brace < 0 or key.start() < brace):
            out.append("{" + chunk[key.start():] + "}")     # '"actions": [...]' without its braces
        if brace >= 0:
            out.append(chunk[brace:])
    return out


def load_json(reply: Any) -> Any:
    """The first JSON object or list in a reply (repaired as needed), or None."""
    return _load(_text(reply))


@functools.lru_cache(maxsize=32)
def _load(text: str) -> Any:
    # cached: each reader looks at a reply's JSON more than once (the values are only ever read)
    for chunk in _chunks(text):
        value = _decode(chunk)
        if value is not None:
            return value
    return None


def _norm_key(key: Any) -> str:
    return re.sub(r"[^a-z]", "", str(key).lower())


def find_key(data: Any, aliases: frozenset, depth: int = 0) -> tuple[bool, Any]:
    """(found, value) of the first key in `aliases`, breadth first within each dict, down to MAX_DEPTH."""
    if depth > MAX_DEPTH:
        return False, None
    if isinstance(data, dict):
        for k, v in data.items():
            if _norm_key(k) in aliases:
                return True, v
        children = list(data.values())
    elif isinstance(data, list):
        children = data
    else:
        return False, None
    for child in children:
        found, value = find_key(child, aliases, depth + 1)
        if found:
            return True, value
    return False, None


# -------------------------------------------------------------------------------------------- action words
def _words(text: Any) -> str:
    """Lower case, possessives and punctuation gone, single spaces."""
    t = str(text).lower().replace("'s ", " ").replace("_", " ").replace("-", " ")
    return re.sub(r"\s+", " ", re.sub(r"[^a-z0-9 ]+", " ", t)).strip()


def _direction(text: str) -> tuple[str | None, str]:
    """A direction word in `text` (normalised) and the text without it."""
    m = _DIRECTION_RE.search(text)
    if not m:
        return None, text
    return DIRECTION_WORDS[m.group(1)], (text[: m.start()] + " " + text[m.end():]).strip()


# every action word -> its primitive, longest first, so "close the gripper" wins over "close", "pick up" over "pick"
_VERBS = sorted({**{w: prims.normalize(w) for w in (*prims.NAMES, *prims.SYNONYMS)}, **EXTRA_SYNONYMS}.items(),
                key=lambda kv: len(kv[0]), reverse=True)


def _read_verb(t: str) -> tuple[str, str | None, str] | None:
    m = _MOVE_DIRECTION.match(t)
    if m:
        return "push", DIRECTION_WORDS[m.group(1)], m.group(2).strip()
    for word, name in _VERBS:
        if t == word or t.startswith(word + " "):
            return prims.parse(name + t[len(word):])         # the primitive's own name: parse finds directions
    return None


def read_action(text: Any) -> tuple[str, str | None, str] | None:
    """(primitive, direction, rest of the text) from action words like 'Clamp the cola can', 'move left',
    'screw', 'open the gripper'; a verb later in a sentence is found too ('I will clamp it'). None if none."""
    t = _FILLER.sub("", _words(text)[:300]).strip()
    if not t:
        return None
    words = t.split(" ")
    for start in range(min(len(words), 12)):
        got = _read_verb(" ".join(words[start:]))
        if got is not None:
            name, direction, rest = got
            if name in DIRECTIONAL and direction is None:
                direction, rest = _direction(rest)
            return name, direction if name in DIRECTIONAL else None, re.sub(r"^(the|a|an)\s+", "", rest).strip()
    return None


# ------------------------------------------------------------------------------------------------ targets
@dataclass(frozen=True)
class _Candidate:
    name: str
    phrases: tuple[str, ...]        # the name first, then catalogue synonyms
    color: str = ""
    shape: str = ""
    category: str = ""


def _candidates(objects: Sequence[Any]) -> list[_Candidate]:
    out = []
    for o in objects or ():
        if isinstance(o, dict):
            name = str(o.get("name", ""))
            color, shape, category = (str(o.get(k, "")) for k in ("color", "shape", "category"))
        else:
            name, color, shape, category = str(o), "", "", ""
        spec = catalog.BY_NAME.get(name)
        if spec is not None:
            color, shape, category = color or spec.color, shape or spec.shape, category or spec.category
        synonyms = tuple(_words(s) for s in spec.synonyms) if spec else ()
        if name and name not in (DOOR, HANDLE):
            out.append(_Candidate(name, (_words(name), *synonyms), color, shape, category))
    return out


def _has(text: str, phrase: str) -> bool:
    return bool(phrase) and re.search(rf"\b{re.escape(phrase)}\b", text) is not None


def _score(t: str, words: set[str], c: _Candidate, nouns: set[str]) -> int:
    """How well target text `t` fits an object: its name counts most, then a synonym, words of its name,
    its colour, shape and category; a colour that is not its own, or a noun that only other objects are
    called by ('the blue cup' for the water bottle), counts against it."""
    score = 0
    own = {w for p in c.phrases for w in p.split()}
    if words & (nouns - own):
        score -= 3
    if _has(t, c.phrases[0]):
        score = 10 + len(c.phrases[0].split())
    elif any(_has(t, p) for p in c.phrases[1:]):
        score = 6 + max(len(p.split()) for p in c.phrases[1:] if _has(t, p))
    score += 3 * len(words & set(c.phrases[0].split()))
    if c.color and c.color in words:
        score += 2
    elif words & (COLOURS - {c.color}):
        score -= 8
    if words & SHAPE_WORDS.get(c.shape, frozenset()):
        score += 2
    if c.category and c.category in words:
        score += 2
    return score


def match_target(text: Any, objects: Sequence[Any], default: str | None = None) -> tuple[str | None, str]:
    """(name, "") for the scene object, "door" or "door handle" that `text` names, else (None, reason).
    Near misses match ('the red cola can' -> 'cola can', 'cola cna' -> 'cola can'); words that name no object
    ('it', 'the gripper') give `default` when there is one; an ambiguous text ('the bottle' with two) fails."""
    t = re.sub(r"^(?:(?:the|a|an|to|towards?|on|onto|at|of|with|over|near|target|object)\s+)+", "",
               _words(text)[:200]).strip()
    if not t or t in GENERIC:
        return (default, "") if default else (None, f"the target {str(text)[:60]!r} names no object")
    if t in NONE_WORDS:
        return None, "the reply names no object"
    cands = _candidates(objects)
    names = [c.name for c in cands]
    if t in names:
        return t, ""
    words = set(t.split())
    if words & {"door", "cabinet", "cupboard"} or t == "handle":
        return (HANDLE if "handle" in words else DOOR), ""
    nouns = {w for c in cands for p in c.phrases for w in p.split()} - COLOURS
    scored = sorted(((_score(t, words, c, nouns), c.name) for c in cands), reverse=True)
    if scored and scored[0][0] >= 2 and (len(scored) == 1 or scored[0][0] > scored[1][0]):
        return scored[0][1], ""
    phrases = {p: c.name for c in cands for p in c.phrases}
    close = difflib.get_close_matches(t, list(phrases), n=1, cutoff=0.8)
    if close:
        return phrases[close[0]], ""
    why = "could mean several objects" if scored and scored[0][0] >= 2 else "matches no object"
    return None, f"the target {str(text)[:60]!r} {why} (scene: {', '.join(names) or 'no objects'}, door, door handle)"


# --------------------------------------------------------------------------------------- one action, a plan
def _field(item: dict, aliases: frozenset) -> Any:
    for k, v in item.items():
        if _norm_key(k) in aliases:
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
            if isinstance(text, str) and (direction := _direction(_words(text))[0]):
                break
    if name in DIRECTIONAL and isinstance(target_text, str):
        target_text = _direction(_words(target_text))[1]
    if name in ("move up", "move down") and isinstance(target_text, str):   # "lift it up"
        target_text = re.sub(r"\b(?:up|down|upwards?|downwards?|please)\b", " ", _words(target_text))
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
    text = _text(reply)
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
    text = _text(reply)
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
    text = _text(reply)
    data = load_json(text)
    if data is not None:
        found, value = find_key(data, KEYS[key])
        if found and isinstance(value, str) and value.strip():
            return re.sub(r"\s+", " ", value).strip()[:600]
        if not found:                                          # JSON under another key: its strings
            said = " ".join(v.strip() for v in _strings(data) if v.strip())
            if re.search(r"[A-Za-z]{2}", said):
                return re.sub(r"\s+", " ", said)[:600]
    prose = re.sub(r"```[A-Za-z]*|[{}\[\]\"]", " ", text)
    prose = re.sub(rf"^\s*(?:{key}|output|answer)\s*:\s*", "", prose.strip(), flags=re.I)
    prose = re.sub(r"\s+", " ", prose).strip()
    return prose[:600] if re.search(r"[A-Za-z]{2}", prose) else None


def _strings(data: Any, depth: int = 0) -> list[str]:
    if depth > MAX_DEPTH:
        return []
    if isinstance(data, str):
        return [data]
    values = data.values() if isinstance(data, dict) else data if isinstance(data, list) else ()
    return [s for v in list(values)[:32] for s in _strings(v, depth + 1)]


def read_target(reply: Any, objects: Sequence[Any]) -> tuple[str | None, str]:
    """The object a `target_prompt` reply names: (name, "") or (None, reason), 'none' included."""
    text = _text(reply)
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
    text = _text(reply)
    instruction = read_text(text, "instruction") if load_json(text) is not None else None
    actions = read_actions(text, objects)
    problems = list(actions.problems)
    now = read_do_action(text, objects) if find_key(load_json(text), KEYS["do_action"])[0] else None
    do_action = now.primitive if now is not None and now.ok else None
    if do_action is None and actions.primitives:
        do_action = actions.primitives[0]
        problems.append("no usable do_action: the first action is taken")
    return NewTask(instruction, actions.primitives, do_action, tuple(problems))


def json_complete(text: str) -> bool:
    """Has the first JSON object or list in `text` been closed? (Generation stops there: a model that has
    finished its JSON has nothing more to say that the reader wants.) Quotes are tracked, so braces inside
    strings do not count."""
    depth, in_string, escaped, opened = 0, False, False, False
    for ch in text[:MAX_CHARS]:
        if in_string:
            escaped, in_string = (False, True) if escaped else (ch == "\\", ch != '"')
        elif ch == '"':
            in_string = True
        elif ch in "{[":
            depth, opened = depth + 1, True
        elif ch in "}]" and opened:
            depth -= 1
            if depth == 0:
                return True
    return False
