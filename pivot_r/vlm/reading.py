"""Reading an instruction: which skill it asks for, the phrases for its objects and a direction, before grounding.

Cue patterns on the instruction, with its noun phrases (`phrases.chunk`) masked as "X", weigh the verb and
direction ("knock over", "push ... to the left", "put X next to X"); the bundled MiniLM adds how close the
instruction is to each skill's description (`Skill.does` and a few phrases below) where the cues say nothing.

Instructions outside the skills get an honest answer (paper appendix, "new instructions" / "new tasks"): a
warning about an object at the table's edge becomes the learned skill "push it forward" (away from the edge),
and "move X to the left" with no push becomes a new composition of learned primitives (close to, grasp, move
up, push left, move down, release), read with skill `NEW_TASK` and the reason in `Reading.note`.

What an instruction says not to act on (`phrases.negations`: "do not pick up the apple, ...", "leave the mug
alone", "anything except the can") is no candidate for its target (`Reading.excluded`) and no cue for its skill;
two objects for a one-object skill ("pick up the apple and the cola can") and an instruction that says only
what not to do are `NoMatchingObject`, with the reason, as is one too long to read (`lexicon.too_long`).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pivot_r.sim import skills
from pivot_r.vlm.base import NoMatchingObject
from pivot_r.vlm.encoder import default_encoder
from pivot_r.vlm.lexicon import join_words, tokens, too_long
from pivot_r.vlm.phrases import DOOR_WORDS, Chunk, chunk, clauses, negations

NEW_TASK = "new task"   # the skill of a reading no MiniWave skill does: a plan composed of learned primitives

# Verb and direction cues, matched on the instruction with its object phrases masked.
_PUSH_VERBS = r"push|pushes|pushing|pushed|shove|shoving|nudge|nudging|slide|sliding|bump|poke|scoot|shunt|budge|tap"
_FRONT = (r"\bforwards?\b|\bahead\b|\baway(?! from (?:the |that |this )?(?!you\b|me\b|robot\b|yourself\b)\w)|"
          r"\b(?:farther|further) (?:away|back|off|out|from (?:you|me|the robot|yourself))\b|"
          r"\b(?:towards?|to) the (?:back|far|rear|cabinet|wall|other side|cupboard)\b|\bfar (?:side|edge|end)\b|"
          r"\bback of the table\b|\bdeeper\b|\bfurther in\b|\binto the table\b")
# A left/right direction, not a place inside a noun phrase: "to the left" but not "further to the left",
# "to the left of", "on the left".
_SIDEWAYS = re.compile(r"(?<!further )(?<!farther )(?<!furthest )(?<!farthest )(?<!most )(?<!far )"
                       r"\b(?:(?:over |off |sideways |across |away )?(?:to|toward|towards|into) (?:the|your|my) "
                       r"(left|right)(?: hand)?(?: side)?(?! of\b)(?! side of\b)(?! hand side of\b)"
                       r"|(left|right)wards?\b|(?<!the )(?<!on )(?<!at )(?<!far )\b(left|right)(?=\s*(?:[.,;!?]|$|"
                       r"please|a bit|a little|slightly|by|with)))")
_MOVERS = (r"\b(?:put|place|set|move|bring|carry|carries|take|drop|leave|get|position|transfer|relocate|shift|stand|"
           r"rest|lay|park|group|arrange|end|ends|deliver|gather)\w*\b")
_ACTION_VERBS = (rf"\b(?:{_PUSH_VERBS}|pick|grab|lift|raise|hoist|fetch|retrieve|get|bring|hand|give|pass|"
                 r"take|hold|grasp|snatch|collect|knock|topple|tip|put|set|place|lower|rest|release|drop|move|"
                 r"carry|leave|make|find|locate|go|shift|roll|flip)\w*\b")
_DANGER = re.compile(r"\b(?:edge|brink|fall off|falling off|about to fall|dangerous|danger|unsafe|careful|"
                     r"precarious|risky|hazard|could fall|might fall|will fall|topple off)\b")


@dataclass(frozen=True)
class Reading:
    """What an instruction asks for, before grounding: a skill, the phrases for its objects, a direction."""
    skill: str
    target_phrase: str | None
    second_phrase: str | None = None
    direction: str | None = None
    note: str = ""
    plan_names: tuple[tuple[str, str, str | None], ...] = ()   # a new task's plan: (primitive, role, direction)
    context: str = ""       # the rest of the instruction: what "something for *that*" refers back to
    wish: str = ""          # the instruction as a wish, when its phrase may not be an object on the table
    excluded: tuple[str, ...] = ()   # phrases it says not to act on ("not the apple", "anything except the mug")


# A few words per skill about what it does, beside the registry's `does`: what the encoder compares with.
_SKILL_TEXTS: dict[str, tuple[str, ...]] = {
    "pick": ("pick it up and hold it up in the air", "take it off the table"),
    "place": ("put it down on the table and let go", "set down what you are holding"),
    "move_near": ("bring it over next to the other object", "put one thing beside another"),
    "open_door": ("open the cabinet so I can get something from inside", "open the cupboard door"),
    "close_door": ("shut the cabinet door", "close the cupboard"),
    "push_front": ("push it forward, away from you", "slide it towards the far side"),
    "push_aside": ("push it sideways to the left or the right", "slide it to one side"),
    "knock_over": ("knock it over so it falls", "tip it over onto its side"),
}
# Cue patterns on the instruction with its noun phrases masked as "X": skill -> (pattern, weight).
_CUES: dict[str, tuple[tuple[str, float], ...]] = {
    "knock_over": ((r"\bknock|\btopple|\btipp?(?:ing|ed|s)?\b.*\bover\b|\bover\b.*\bfall|\bfall(?:s|ing)? ?(?:over|"
                    r"down|onto|on)\b|\bonto its side\b|\bon its side\b|\b(?:push|shove|bump)\w* (?:x|it) over\b|"
                    r"\boverturn|\btumble|\bflip\w* (?:x|it)? ?over\b|\bbring (?:x|it) down\b|\bfall\b|\btip\b|"
                    r"\bupset\b|\bbowl\w* (?:x|it)? ?over\b|\bkeel", 3.0),),
    "push_front": ((rf"\b(?:{_PUSH_VERBS}|move|moving|shift|send|roll)\w*\b", 0.8), (_FRONT, 2.2)),
    "push_aside": ((rf"\b(?:{_PUSH_VERBS}|shift)\w*\b", 1.0), (r"\bsideways\b|\baside\b|\bto one side\b", 1.5)),
    "pick": ((r"\b(?:get|bring|fetch|hand|give|pass|take|grab)\w* (?:me |us |them |him |her )?(?:x|it|them|one)\b",
              1.0),
             (r"\bpick\w*\b|\bgrab|\blift|\braise|\bhoist|\bfetch|\bretrieve|\bget (?:me )?x\b|\bbring me\b|"
              r"\bhand me\b|\bgive me\b|\bpass me\b|\bhold (?:x|it) (?:up|above|aloft|high)|\bgrasp|\bsnatch|"
              r"\boff the table\b|\binto the air\b|\bin the air\b|\bup\b|\baloft\b|\bhigh\b|\btake x\b|"
              r"\bcollect|\bget hold\b|\bneed x\b|\bwant x\b|\blooking for\b|\bcould use\b|\bclutch", 1.5),),
    "place": ((r"\b(?:put|set|place|lower|rest|lay|release|drop|leave|stand|return|settle)\w*\b.*\b(?:down|"
               r"on (?:the |x )?(?:table|tabletop|surface|counter)|onto (?:the )?(?:table|tabletop)|back)\b|"
               r"\blet go\b|\brelease|\bunclamp|\bput (?:x|it) down\b|\bset (?:x|it)? ?down\b|\blower", 2.0),
              (r"\b(?:you are|you have been|is) (?:holding|carrying|gripping)\b|\bin your (?:hand|gripper|grip|"
               r"fingers)\b|\bgripper is holding\b|\byou have (?:picked up|got|grabbed)\b|\bpicked up x\b|"
               r"\bholding\b|\bcarrying\b", 2.5)),
    "open_door": ((r"\bopen|\bget (?:something |\w+ )?(?:out|from)\b|\binside\b|\baccess|\breach (?:in|into)\b|"
                   r"\blook (?:in|inside)\b|\bstored\b|\bkept\b|\bunlock|\bwhat is in\b|\breachable\b", 2.0),),
    "close_door": ((r"\bclos(?:e|es|ed|ing)\b|\bshut|\bleft open\b|\bkeep (?:\w+ )*out\b|\bfall out\b|\bdone with\b|"
                    r"\bforgot to close\b|\bdust\b|\bseal|\bopen like that\b|\bnot leave\b.*\bopen\b|"
                    r"\bstill open\b|\bwide open\b|\bis open\b", 2.2),),
}
_DOOR_IS_OPEN = re.compile(r"\bleft (?:\w+ ){0,3}open\b|\b(?:is|was|are|were|been|still|stands|standing|wide) "
                           r"(?:\w+ )?open\b|\bopen like that\b|\bkept open\b|\bstayed open\b")


def _skill_scores(masked: str, full: str, direction: str | None, front: bool, has_destination: bool,
                  held: bool) -> dict[str, float]:
    """Cue evidence per skill, plus the encoder's similarity of the instruction to each skill's description."""
    score = {s: 0.0 for s in skills.SKILLS}
    for skill, cues in _CUES.items():
        for pattern, weight in cues:
            if re.search(pattern, masked):
                score[skill] += weight
    door = bool(DOOR_WORDS.search(full))
    for s in skills.DOOR_SKILLS:
        score[s] = score[s] if door else score[s] - 5.0
    if door and _DOOR_IS_OPEN.search(masked):
        # "someone left the cupboard open": "open" says how the door is, and that is what to undo
        score["close_door"] += 2.5
        score["open_door"] -= 2.0
    if door:
        for s in ("pick", "place", "move_near", "push_front", "push_aside", "knock_over"):
            score[s] -= 1.0
    if direction in ("left", "right"):
        score["push_aside"] += 2.0
    else:
        score["push_aside"] -= 2.5   # push_aside cannot be done without a side
    if not front:
        score["push_front"] -= 1.5
    if has_destination:
        score["move_near"] += 3.0
    else:
        score["move_near"] -= 3.0
    score["pick"] += 0.3         # the usual request when nothing else is said ("I'm thirsty")
    if held:
        score["place"] += 2.0    # something is already in the gripper: MiniWave's only such skill is place
    if score["knock_over"] > 0:
        score["push_front"] -= 1.5
    enc = default_encoder()
    sims = {}
    for s in skills.SKILLS:
        texts = (skills.get(s).does,) + _SKILL_TEXTS[s]
        sims[s] = float(np.max(enc.similarity(masked.replace(" x", " it"), texts)))
    for s in skills.SKILLS:
        score[s] += 2.0 * sims[s]
    return score


def _direction(text: str) -> str | None:
    """The last left/right direction of motion in the instruction (not a place inside a noun phrase)."""
    found = [next(g for g in m.groups() if g) for m in _SIDEWAYS.finditer(text)]
    return found[-1] if found else None


def read(instruction: str, held: Sequence[str] = ()) -> Reading:
    """The skill, object phrases and direction an instruction asks for (no grounding yet).
    `held`: names of objects already off the table in the gripper (a cue for place)."""
    if not isinstance(instruction, str):
        raise ValueError(f"an instruction is a string, not {type(instruction).__name__} ({instruction!r})")
    if why := too_long(instruction):
        raise NoMatchingObject(why)
    if not tokens(instruction):
        raise NoMatchingObject(f"the instruction {instruction!r} has no words, so it refers to nothing")
    toks, chunks = chunk(instruction)
    text = " ".join(toks)
    # What it says not to act on ("do not pick up the apple", "anything except the mug") is never the target.
    negated_ids, negated_spans = negations(toks, chunks)
    negated = {chunks[i] for i in negated_ids}
    named = [c for c in chunks if not c.place and not c.pronoun]
    it = next((c for c in chunks if c.pronoun and c not in negated), None)
    back = [c for c in named if c in negated and it is not None and c.start < it.start]
    if back and all(c in negated for c in named):
        # "I don't need something fruity to drink; tip *it* over": what was negated was the need, and "it"
        # refers back to the phrase, which is the target
        negated.discard(back[-1])
    objects_np = [c for c in named if c not in negated]
    excluded = tuple(c.text for c in named if c in negated)
    masked = list(toks)
    for c in named:
        masked[c.start:c.end] = ["x"] + [""] * (c.end - c.start - 1)
    if negated_spans:   # what not to do is no cue for what to do, when the instruction asks for something else
        kept = list(masked)
        for a, b in negated_spans:
            kept[a:b] = [""] * (b - a)
        if re.search(_ACTION_VERBS, " ".join(kept)):
            masked = kept
    # idioms that look like cues: "go ahead and ..." is no motion forward
    masked_text = re.sub(r"\s+", " ", " ".join(masked)).strip()
    masked_text = re.sub(r"\b(?:go|goes|going) ahead\b", "", masked_text).strip()
    direction = _direction(masked_text)
    front = re.search(_FRONT, masked_text) is not None
    # A destination: an object phrase after a marker, with the object to move (or "it") before it, and a verb
    # that moves things ("put A next to B"; "pick up the can next to the apple" is a relation instead).
    things_or_it = [c for c in chunks if not c.place and c not in negated]
    dest = [c for c in objects_np if c.after and any(o.start < c.start for o in things_or_it)]
    mover = re.search(_MOVERS, masked_text) is not None
    scores = _skill_scores(masked_text, text, direction, front, bool(dest) and mover, bool(held))
    skill = max(scores, key=scores.get)
    note = ""

    # New instructions and tasks (paper appendix): answered with learned skills and primitives.
    carry = re.search(r"\b(?:move|carry|bring|take|put|place|transfer|relocate|shift|set)\w*\b", masked_text)
    push = re.search(rf"\b(?:{_PUSH_VERBS})\w*\b|\bsideways\b|\baside\b|\bpush\b", masked_text)
    if direction in ("left", "right") and carry and not push and not dest:
        target = objects_np[0].text if objects_np else None
        return Reading(NEW_TASK, target, None, direction,
                       f"new task: no skill moves an object to the {direction} without pushing it; composed from "
                       f"learned primitives (pick it up, push {direction}, put it down)",
                       (("close to", "t", None), ("grasp", "t", None), ("move up", "t", None),
                        ("push", "t", direction), ("move down", "t", None), ("release", "t", None)),
                       excluded=excluded)
    if max(scores[s] - 2.0 for s in skills.SKILLS) < 0.5 and _DANGER.search(text) and objects_np:
        return Reading("push_front", objects_np[0].text, None, None,
                       "new instruction: an object at the table's edge is a danger; read as the learned skill "
                       "'push it forward', away from the edge", excluded=excluded)

    if skill in skills.DOOR_SKILLS:
        return Reading(skill, None, note=note)
    if skill == "move_near":
        first = next((c for c in objects_np if not c.after or c.after in ("to", "with")), None)
        second = next((c for c in dest if c is not first), None)
        if first is None or second is None:
            raise NoMatchingObject(f"{instruction!r}: found no second object to move the first one near")
        return Reading(skill, first.text, second.text, None, note, excluded=excluded)
    if not objects_np:   # "I'm thirsty": the whole instruction says what is wanted
        if skill == "place" and held:
            return Reading(skill, "it", None, None, note, excluded=excluded)
        if excluded:
            raise NoMatchingObject(f"{instruction!r} says only what not to act on ({', '.join(excluded)}), not "
                                   "what to act on")
        return Reading(skill, f"something {_intent_text(toks)}", None, direction if skill == "push_aside" else None,
                       note)
    # Of several object phrases, the one in a clause with an action verb ("I spilled my coffee, *hand me
    # something to mop it up*"); a destination-looking split was a relation ("pick up the can next to the
    # apple"), so the phrase runs on through it.
    acting = {c.clause for c in chunks if re.search(_ACTION_VERBS, " ".join(toks[_clause_start(toks, c):c.start]))}
    first = next((c for c in objects_np if c.clause in acting), objects_np[0])
    other = next((c for c in objects_np if c is not first and _coordinated(toks, first, c)), None)
    if other is not None:   # "pick up the apple and the cola can": which one? Not simply the first
        raise NoMatchingObject(f"{instruction!r} names two targets, {first.text!r} and {other.text!r}, and "
                               f"{skill} acts on one object at a time: say which one")
    # A phrase that no action verb governs is what the sentence is about, not necessarily an object on the
    # table ("*my coffee* needs a splash of something", "*the puppy* wants to play"), and an indefinite one may
    # be an activity ("I'm going for *a jog*"): if it names nothing there, the whole instruction is read as a
    # wish. "Pick up *the banana*" stays a failure: a definite object of a verb must be on the table.
    definite = bool(first.words) and first.words[0] in ("the", "this", "that", "these", "those")
    wish = "" if first.clause in acting and definite else _intent_text(toks)
    phrase = first.text
    nxt = next((c for c in chunks if c.start >= first.end and c.after and c not in negated), None)
    if nxt is not None and not nxt.place and nxt.after not in ("to", "toward", "towards", "with"):
        phrase = join_words(toks[first.start:nxt.end])
    context = join_words([w for k, w in enumerate(toks) if not first.start <= k < first.end
                               and w not in ".,;:!?"])
    return Reading(skill, phrase, None, direction if skill == "push_aside" else None, note, context=context,
                   wish=wish, excluded=excluded)


# What may follow the second of two coordinated objects in its clause ("and the cola can *too*").
_COORDINATION_TAIL = frozenset({"too", "also", "as", "well", "please", "both", "together", "at", "once", "now",
                                ".", "!", "?"})


def _coordinated(toks: list[str], first: Chunk, c: Chunk) -> bool:
    """Is `c` a second object joined to `first` ("pick up the apple *and the cola can*", "..., then the mug"):
    the clause right after first's, opened by "and" / "then" / a comma, is `c` and nothing more?"""
    spans = clauses(toks)
    a, b = spans[c.clause]
    return (c.clause == first.clause + 1 and c.start == a and not c.after and a > 0
            and toks[a - 1] in ("and", "then", ",") and first.end == spans[first.clause][1]
            and all(w in _COORDINATION_TAIL for w in toks[c.end:b]))


def _clause_start(toks: list[str], c: Chunk) -> int:
    """Start of the clause that holds chunk c."""
    return next(a for a, b in clauses(toks) if a <= c.start < b)


def _intent_text(toks: list[str]) -> str:
    """An instruction with no noun phrase ("I'm thirsty"), as one description by purpose."""
    return join_words([w for w in toks if w not in ".,;:!?"])
