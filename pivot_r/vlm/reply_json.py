"""Finding the JSON in a language model's reply, however it is written.

Models wrap their JSON in code fences and chatter, use single quotes, leave trailing commas, drop the colon
after a key (the paper's own format has `"do_action" {`) and stop halfway. `load_json` looks in each fenced
block, then the whole text, each from its first key, brace or bracket, puts missing colons and braces back and
hands the rest to `json-repair`; `find_key` then looks for an answer under any of its aliases at any depth.
Nothing here raises on what a model writes: the worst reply is None.
"""
from __future__ import annotations

import functools
import json
import re
from typing import Any

import json_repair

MAX_CHARS = 8000           # longer replies are cut: the reader's time stays bounded whatever a model writes
MAX_DEPTH = 8              # how deep keys are looked for in nested JSON

_MISSING_COLON = re.compile(r"""(["'][A-Za-z_ ]{1,40}["'])\s*(?=[\[{])""")   # '"do_action" {' -> '"do_action": {'
_LEADING_KEY = re.compile(r"""["'][A-Za-z_][A-Za-z_ ]{0,40}["']\s*:""")   # quoted: prose "Sure: {...}" is no key
_FENCE = re.compile(r"```[A-Za-z]*[ \t]*\n?(.*?)(?:```|\Z)", re.S)


def as_text(reply: Any) -> tuple[str, str]:
    """(the reply as text cut at MAX_CHARS, "") or ("", why not): a reply that cannot be written as text (a
    `__str__` that raises, a list nested too deep to print) is an unusable reply, never an exception."""
    if reply is None:
        return "", ""
    try:
        text = reply if isinstance(reply, str) else str(reply)
        if not isinstance(text, str):
            raise TypeError(f"__str__ returned {type(text).__name__}")
        return str.__str__(text)[:MAX_CHARS], ""   # a plain str: no subclass's own slicing
    except Exception as e:   # RecursionError for a 10,000-deep list; whatever a __str__ raises
        return "", f"the reply cannot be read as text ({type(e).__name__} from a {type(reply).__name__})"


def clip(reply: Any) -> str:
    """A reply as text, cut at MAX_CHARS ("" when it cannot be read as text: `as_text` says why)."""
    return as_text(reply)[0]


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
    return _load(clip(reply))


@functools.lru_cache(maxsize=32)
def _load(text: str) -> Any:
    # cached: each reader looks at a reply's JSON more than once (the values are only ever read)
    for chunk in _chunks(text):
        value = _decode(chunk)
        if value is not None:
            return value
    return None


def norm_key(key: Any) -> str:
    """A key as aliases are written: lower case, letters only ("Do_Action" -> "doaction")."""
    return re.sub(r"[^a-z]", "", str(key).lower())


def find_key(data: Any, aliases: frozenset, depth: int = 0) -> tuple[bool, Any]:
    """(found, value) of the first key in `aliases`, breadth first within each dict, down to MAX_DEPTH."""
    if depth > MAX_DEPTH:
        return False, None
    if isinstance(data, dict):
        for k, v in data.items():
            if norm_key(k) in aliases:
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


def strings(data: Any, depth: int = 0) -> list[str]:
    """Every string in a JSON value, depth first (a reply's text when its key is not the one asked for)."""
    if depth > MAX_DEPTH:
        return []
    if isinstance(data, str):
        return [data]
    values = data.values() if isinstance(data, dict) else data if isinstance(data, list) else ()
    return [s for v in list(values)[:32] for s in strings(v, depth + 1)]


def json_complete(text: str) -> bool:
    """Has the first JSON object or list in `text` been closed? (Generation stops there: a model that has
    finished its JSON has nothing more to say that the reader wants.) Quotes are tracked, so braces inside
    strings do not count."""
    depth, in_string, escaped, opened = 0, False, False, False
    for ch in clip(text):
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
