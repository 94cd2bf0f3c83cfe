"""The `grounded` parser: the paper's VLM stage without a VLM and without privileged progress (DESIGN §10).

Three steps, each from what a robot could know:
  1. *Read the instruction* (`read`): split it into clauses and noun phrases, find the skill from verb and
     direction cues ("knock over", "push ... to the left", "put ... next to ..."), with the bundled MiniLM
     comparing the instruction with each skill's description (`Skill.does`) where the cues say nothing.
  2. *Ground the noun phrases* (`grounding.resolve`) on the object list, `info["objects"]` -- perfect
     perception: every number this parser produces assumes it. The skill's plan comes from the skill registry.
  3. *Track progress* (`ProgressTracker`) through the plan from observations only: the end effector's position
     and gripper opening (`obs.state`, with its history) and the objects' positions (`obs.objects`). It never
     reads the simulator's progress (`info["primitive"]`, `primitive_index`, `plan`, `success`, `target`) nor
     contacts: "close to" is done when the hand has reached the object, "grasp" when the fingers have closed on
     something of the object's width there, "move up" when the object has risen with the hand, and so on.

Instructions outside the skills get an honest answer (paper appendix, "new instructions" / "new tasks"): a
warning about an object at the table's edge becomes the learned skill "push it forward" (away from the edge),
and "move X to the left" with no push becomes a new composition of learned primitives (close to, grasp, move
up, push left, move down, release), with `TaskPlan.skill == "new task"` and the reason in `Parse.note`.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..primitives import Primitive
from ..sim import grasp as grasp_geometry
from ..sim import objects as catalogue
from ..sim import scene, skills
from . import grounding
from .base import NoMatchingObject, Observation, Parse, PrimitiveParser, TaskPlan
from .grounding import Thing, default_encoder, tokens

NEW_TASK = "new task"
WISH_MIN = 0.5   # cosine a whole instruction read as a wish needs, after its noun phrase named nothing there

# ------------------------------------------------------------------------------------------- reading words
# Noun-phrase openers at the level of the sentence.
# ("I spilled *my coffee*, hand me something to mop it up": of several, the phrase in the verb's clause is the one.)
_NP_START = frozenset({"the", "a", "an", "something", "anything", "some", "whatever", "this", "those", "these",
                       "what", "whichever", "my", "your", "its", "his", "her", "their"})
_ANAPHORS = frozenset({"it", "its", "that", "this", "their", "his", "her", "them", "these", "those", "one"})
# Noun phrases that are places, not objects ("the table", "the far side of the table", "your left").
_PLACE_WORDS = frozenset({"table", "tabletop", "air", "floor", "ground", "counter", "surface", "side", "edge",
                          "end", "back", "front", "left", "right", "far", "robot", "gripper", "hand", "way",
                          "spot", "place", "position", "bit", "little", "moment", "top", "other", "rear", "centre",
                          "center", "middle", "fingers", "grip", "direction", "sideways", "you", "me", "it",
                          "push", "shove", "nudge", "bump", "tap", "poke", "try", "go", "hand", "lot", "wall",
                          "cabinet", "cupboard", "door", "inside", "distance", "ways", "centimetres",
                          "centimeters", "inches", "cm", "few", "couple", "second", "edge", "camera"})
# Where a noun phrase ends and the rest of the verb phrase begins ("pick the glue *up for me*").
_TAIL_START = frozenset({"off", "into", "onto", "up", "down", "for", "toward", "towards", "forward", "forwards",
                         "away", "slightly", "over", "sideways", "aside", "back", "so", "until", "once", "while",
                         "letting", "moving", "then", "please", "now", "gently", "carefully", "quickly", "fully",
                         "right", "left", "again", "upward", "upwards", "downward", "ahead", "out", "above",
                         "onto", "along", "across", "around", "further", "farther", "somewhat", "instead",
                         "if", "because", "since", "as", "open", "shut", "closed", "leftward", "leftwards",
                         "rightward", "rightwards", "sideway", "fall", "falls", "topple", "topples", "tumble",
                         "drop", "stand", "tip"})
_TAIL_PHRASES = (("a", "little"), ("a", "bit"), ("a", "few"), ("on", "the", "table"), ("on", "the", "tabletop"),
                 ("to", "the", "left"), ("to", "the", "right"), ("by", "pushing"), ("with", "a", "push"),
                 ("on", "to"), ("to", "end", "up"), ("from", "the", "table"), ("in", "the", "air"),
                 ("on", "its", "side"), ("on", "the", "counter"), ("with", "the", "gripper"),
                 ("to", "the", "side"), ("to", "the", "back"), ("to", "the", "front"))
_PREPOSITIONS = frozenset({"of", "to", "on", "at", "in", "from", "behind", "near", "by", "beside", "than", "and",
                           "between", "with", "for", "like", "into", "onto", "toward", "towards", "past", "besides",
                           "alongside", "nearest", "closest", "under", "over", "above", "below", "inside"})
_EVENT_NOUNS = frozenset({"push", "shove", "nudge", "bump", "tap", "poke", "try", "go", "hand", "kick", "flick",
                          "knock", "lift"})
_MOTION_TAILS = frozenset({"away", "forward", "forwards", "ahead", "aside", "sideways", "leftward", "leftwards",
                           "rightward", "rightwards", "off", "into", "onto", "over"})
_KEEPS_AWAY = frozenset({"further", "farther", "far", "furthest", "farthest", "most", "is", "are", "sits", "stands",
                         "that", "which", "lies", "located", "placed", "right", "straight", "way"})
# Words after which "to" belongs to a relation inside the phrase ("the one closest to the can").
_RELATION_WORDS = frozenset({"closest", "nearest", "closer", "nearer", "close", "near", "next", "farthest",
                             "furthest", "farther", "further", "far", "away", "front", "back", "left", "right",
                             "side", "adjacent", "opposite", "relative", "similar", "compared", "up"})
# Relative-clause openers: after them, words belong to the noun phrase ("the one *that is further from you*").
_RELATIVE = frozenset({"that", "which", "who", "whose", "where"})
# Destination markers of move_near: "put A *next to* B".
_DESTINATIONS: tuple[tuple[str, ...], ...] = tuple(sorted((tuple(m.split()) for m in (
    "near", "next to", "beside", "by", "close to", "closer to", "over to", "to", "toward", "towards",
    "alongside", "against", "right by", "right next to", "right beside", "up next to", "up by", "up near",
    "up beside", "over beside", "over by", "over near", "over next to", "beside of", "close by", "nearby",
    "in front of", "behind", "with", "near to", "adjacent to", "up against", "together with", "so it is next to",
    "so it is near", "so that it is next to", "so it sits next to", "so it is beside", "so it is by",
    "so it is close to", "so that it is near", "so that it is beside", "so it touches", "until it is next to",
    "until it is near", "until it touches", "up close to", "over close to")), key=len, reverse=True))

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
class Chunk:
    """A noun phrase of the instruction: its words and where it stands."""
    words: tuple[str, ...]
    start: int
    end: int            # exclusive, in the instruction's token list
    after: str = ""     # the destination marker right before it ("next to"), if any
    clause: int = 0     # which clause of the instruction it is in

    @property
    def text(self) -> str:
        return grounding._join(self.words)

    @property
    def pronoun(self) -> bool:
        return self.words in (("it",), ("them",), ("that",), ("this",), ("one",))

    @property
    def place(self) -> bool:
        """A place ("the far side of the table"), or the cabinet and its door, rather than an object."""
        content = [w for w in self.words if w not in grounding.STOPWORDS or w in _PLACE_WORDS]
        if any(_DOOR_WORDS.fullmatch(w) for w in content) and not any(
                w in grounding._catalogue_name_words() for w in content):
            return True
        return bool(content) and all(w in _PLACE_WORDS or w in grounding.SIDE_WORDS for w in content)


def _clauses(toks: list[str]) -> list[tuple[int, int]]:
    """Spans of clauses: split at punctuation and at "and" / "then" / "but" (not the "and" of "between A and B")."""
    spans, start, between_open = [], 0, False
    for i, w in enumerate(toks):
        if w == "between" or (w == "of" and toks[i - 1:i] in (["middle"], ["midway"], ["centre"], ["center"])):
            between_open = True   # "between A and B", "in the middle of A and B": one clause
        if w in ".,;:!?" or (w in ("and", "then", "but") and not between_open):
            if i > start:
                spans.append((start, i))
            start, between_open = i + 1, (False if w != "and" or not between_open else between_open)
        if w == "and" and between_open:
            between_open = False
    if start < len(toks):
        spans.append((start, len(toks)))
    return spans


def _match(toks: list[str], i: int, options: Sequence[tuple[str, ...]]) -> int:
    for m in options:
        if tuple(toks[i:i + len(m)]) == m:
            return len(m)
    return 0


def chunk(instruction: str) -> tuple[list[str], list[Chunk]]:
    """The instruction's tokens and its noun phrases (with the destination marker that precedes each, if any)."""
    toks = tokens(instruction)
    chunks: list[Chunk] = []
    for k, (a, b) in enumerate(_clauses(toks)):
        i, marker = a, ""
        while i < b:
            w = toks[i]
            n = _match(toks, i, _DESTINATIONS)
            if n and i + n < b and (toks[i + n] in _NP_START or toks[i + n] == "it"):
                marker = " ".join(toks[i:i + n])
                i += n
                continue
            if w in _NP_START or w == "it":
                j = _np_end(toks, i, b)
                chunks.append(Chunk(tuple(toks[i:j]), i, j, marker, k))
                marker = ""
                i = j
                continue
            i += 1
    return toks, chunks


def _np_end(toks: list[str], i: int, b: int) -> int:
    """Where the noun phrase that starts at i ends: before a tail of the verb phrase or a destination marker,
    unless that word sits in the phrase's relative clause ("the one that is further from you")."""
    if toks[i] == "it":
        return i + 1
    if toks[i] in ("a", "an"):
        for k in range(i + 1, min(i + 3, b)):
            if toks[k] in _EVENT_NOUNS:
                return k + 1  # "give it *a (gentle) push*": an action, not an object
    indefinite = toks[i] in grounding.INDEFINITE
    relative = False
    j = i + 1
    while j < b:
        w, prev = toks[j], toks[j - 1]
        nxt = toks[j + 1] if j + 1 < b else ""
        if w in _RELATIVE or (indefinite and w in grounding.CLAUSE_OPENERS and w not in ("of",)) or (
                prev in grounding.GENERIC_NOUNS and (w in ("for", "i", "you", "we", "used")
                                                     or w == "to" and nxt not in _NP_START)):
            relative = True   # "something *to* drink", "the thing *I* use to ...": the rest describes it
        if not relative and w in ("a", "an", "the") and prev not in _PREPOSITIONS:
            return j          # "give the can *a* push": a second noun phrase begins
        # "next to B" ends the phrase unless it is the relation of "the one that is next to B" or the end of a
        # relation word ("closest | to B", "further | to the right")
        n = _match(toks, j, _DESTINATIONS)
        if w == "to" and _side_of(toks, j, b):
            n = 0             # "the thing to the right of the can": a relation inside the phrase
        if (n and j + n < b and toks[j + n] in _NP_START and not _in_relative(toks, i, j)
                and prev not in _RELATION_WORDS
                and not ((indefinite or relative) and n == 1 and w in ("to", "with", "toward", "towards"))):
            return j
        if not relative and w in ("is", "are", "was", "were", "has", "have") and j > i + 1:
            return j          # "the gripper | is holding ...": a new clause, not part of the phrase
        if relative and not indefinite and w in _MOTION_TAILS and prev not in _KEEPS_AWAY:
            return j          # "the one that is further to the left | away from you": the verb's tail again
        tail = w in _TAIL_START or _match(toks, j, _TAIL_PHRASES)
        if w == "to" and _side_of(toks, j, b):
            tail = False      # "the thing to the right of the can" is a relation, not a direction
        if not relative and tail and j > i + 1:
            if not (w in grounding.SIDE_WORDS and prev in ("the", "far", "very", "most")):  # "the left one"
                return j
        j += 1
    return b


def _side_of(toks: list[str], j: int, b: int) -> bool:
    """Does "to the left/right ... of" start at j ("to the right of", "to the left hand side of")?"""
    if not (j + 2 < b and toks[j + 1] == "the" and toks[j + 2] in grounding.SIDE_WORDS):
        return False
    rest = [w for w in toks[j + 3:min(b, j + 6)] if w not in ("side", "hand")]
    return bool(rest) and rest[0] == "of"


def _in_relative(toks: list[str], i: int, j: int) -> bool:
    """Is position j inside a relative clause of the phrase starting at i, right after its verb
    ("the can that is | next to the apple")?"""
    span = toks[i:j]
    if not any(w in _RELATIVE for w in span):
        return False
    k = max(idx for idx, w in enumerate(span) if w in _RELATIVE)
    between = [w for w in span[k + 1:] if w not in ("is", "are", "sits", "stands", "lies", "located", "placed",
                                                      "standing", "sitting", "lying", "right", "just", "now")]
    return not between


# ------------------------------------------------------------------------------------------- skill reading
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
_DOOR_WORDS = re.compile(r"\b(?:door|cabinet|cupboard|closet|wardrobe|cupboards|cabinets|doors|hatch|panel)\b")


def _skill_scores(masked: str, full: str, direction: str | None, front: bool, has_destination: bool,
                  held: bool) -> dict[str, float]:
    """Cue evidence per skill, plus the encoder's similarity of the instruction to each skill's description."""
    score = {s: 0.0 for s in skills.SKILLS}
    for skill, cues in _CUES.items():
        for pattern, weight in cues:
            if re.search(pattern, masked):
                score[skill] += weight
    door = bool(_DOOR_WORDS.search(full))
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
    if not tokens(instruction):
        raise NoMatchingObject(f"the instruction {instruction!r} has no words, so it refers to nothing")
    toks, chunks = chunk(instruction)
    text = " ".join(toks)
    objects_np = [c for c in chunks if not c.place and not c.pronoun]
    masked = list(toks)
    for c in objects_np:
        masked[c.start:c.end] = ["x"] + [""] * (c.end - c.start - 1)
    # idioms that look like cues: "go ahead and ..." is no motion forward
    masked_text = re.sub(r"\s+", " ", " ".join(masked)).strip()
    masked_text = re.sub(r"\b(?:go|goes|going) ahead\b", "", masked_text).strip()
    direction = _direction(masked_text)
    front = re.search(_FRONT, masked_text) is not None
    # A destination: an object phrase after a marker, with the object to move (or "it") before it, and a verb
    # that moves things ("put A next to B"; "pick up the can next to the apple" is a relation instead).
    things_or_it = [c for c in chunks if not c.place]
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
                        ("push", "t", direction), ("move down", "t", None), ("release", "t", None)))
    if max(scores[s] - 2.0 for s in skills.SKILLS) < 0.5 and _DANGER.search(text) and objects_np:
        return Reading("push_front", objects_np[0].text, None, None,
                       "new instruction: an object at the table's edge is a danger; read as the learned skill "
                       "'push it forward', away from the edge")

    if skill in skills.DOOR_SKILLS:
        return Reading(skill, None, note=note)
    if skill == "move_near":
        first = next((c for c in objects_np if not c.after or c.after in ("to", "with")), None)
        second = next((c for c in dest if c is not first), None)
        if first is None or second is None:
            raise NoMatchingObject(f"{instruction!r}: found no second object to move the first one near")
        return Reading(skill, first.text, second.text, None, note)
    if not objects_np:   # "I'm thirsty": the whole instruction says what is wanted
        if skill == "place" and held:
            return Reading(skill, "it", None, None, note)
        return Reading(skill, f"something {_intent_text(toks)}", None, direction if skill == "push_aside" else None,
                       note)
    # Of several object phrases, the one in a clause with an action verb ("I spilled my coffee, *hand me
    # something to mop it up*"); a destination-looking split was a relation ("pick up the can next to the
    # apple"), so the phrase runs on through it.
    acting = {c.clause for c in chunks if re.search(_ACTION_VERBS, " ".join(toks[_clause_start(toks, c):c.start]))}
    first = next((c for c in objects_np if c.clause in acting), objects_np[0])
    # A phrase that no action verb governs is what the sentence is about, not necessarily an object on the
    # table ("*my coffee* needs a splash of something", "*the puppy* wants to play"), and an indefinite one may
    # be an activity ("I'm going for *a jog*"): if it names nothing there, the whole instruction is read as a
    # wish. "Pick up *the banana*" stays a failure: a definite object of a verb must be on the table.
    definite = bool(first.words) and first.words[0] in ("the", "this", "that", "these", "those")
    wish = "" if first.clause in acting and definite else _intent_text(toks)
    phrase = first.text
    nxt = next((c for c in chunks if c.start >= first.end and c.after), None)
    if nxt is not None and not nxt.place and nxt.after not in ("to", "toward", "towards", "with"):
        phrase = grounding._join(toks[first.start:nxt.end])
    context = grounding._join([w for k, w in enumerate(toks) if not first.start <= k < first.end
                               and w not in ".,;:!?"])
    return Reading(skill, phrase, None, direction if skill == "push_aside" else None, note, context=context,
                   wish=wish)


def _clause_start(toks: list[str], c: Chunk) -> int:
    """Start of the clause that holds chunk c."""
    return next(a for a, b in _clauses(toks) if a <= c.start < b)


def _intent_text(toks: list[str]) -> str:
    """An instruction with no noun phrase ("I'm thirsty"), as one description by purpose."""
    return grounding._join([w for w in toks if w not in ".,;:!?"])


# ------------------------------------------------------------------------------------------- grounding
def ground(instruction: str, objects: Sequence[dict]) -> tuple[Reading, TaskPlan]:
    """Read and ground an instruction on the env's object list: the skill and its plan. Raises NoMatchingObject."""
    scene_things = grounding.things(objects)
    held = [t.name for t in scene_things if t.held]
    r = read(instruction, held)
    if r.skill in skills.DOOR_SKILLS:
        return r, TaskPlan(r.skill, "door", None, None, tuple(skills.plan(r.skill, "door")))
    try:
        target = _ground_phrase(r.target_phrase, scene_things, held if r.skill == "place" else [], r.context)
    except NoMatchingObject:
        if not r.wish:
            raise
        # a second reading after a failed one must be clearly meant
        target = grounding.resolve(f"something {r.wish}", scene_things, meaning_min=WISH_MIN)
    second = None
    if r.skill == "move_near":
        second = grounding.resolve(r.second_phrase, scene_things, exclude=(target,))
    if r.skill == NEW_TASK:
        plan = tuple(Primitive(p, target, d) for p, _, d in r.plan_names)
        return r, TaskPlan(NEW_TASK, target, None, r.direction, plan)
    direction = r.direction
    if r.skill == "push_aside" and direction not in ("left", "right"):
        raise NoMatchingObject(f"{instruction!r}: push it aside, but to which side?")
    return r, TaskPlan(r.skill, target, second, direction, tuple(skills.plan(r.skill, target, second, direction)))


def _ground_phrase(phrase: str | None, scene_things: list[Thing], held: list[str], context: str = "") -> str:
    if phrase in (None, "", "it") or (held and phrase in ("them", "that", "this")):
        if len(held) == 1:
            return held[0]
        raise NoMatchingObject(f"the instruction names no object among {grounding._names(scene_things)}")
    if held:   # place: what is in the hand is the one to put down, if the phrase fits it at all
        try:
            return grounding.resolve(phrase, [t for t in scene_things if t.name in held])
        except NoMatchingObject:
            pass
    words = tokens(phrase)
    anaphoric = context and any(w in _ANAPHORS for w in words[1:] + words[:1])
    if anaphoric:
        # "something for *that*", "its toy": what it refers back to is in the rest of the instruction
        content = [w for w in words if w not in _ANAPHORS and w not in grounding.STOPWORDS
                   and w not in grounding.GENERIC_NOUNS and w not in grounding.INDEFINITE
                   and w not in grounding.CLAUSE_OPENERS]
        with_context = f"something {context} {phrase}"
        attempts = ([with_context] if not content else []) + [phrase, with_context]
    else:
        attempts = [phrase]
    error = None
    for text in attempts:
        try:
            return grounding.resolve(text, scene_things)
        except NoMatchingObject as e:
            error = error or e
    raise error


# ------------------------------------------------------------------------------------------ progress
FINGER_GAP_M = 0.08        # the gripper opening is reported as a fraction of this finger gap
AT_OBJECT_M = 0.012        # close to (grasp): the hand this close to where the fingers hold the object
HOLD_SLACK = 0.012         # held: the finger gap within this of the object's width at the grip
AT_HANDLE_M = 0.010        # close to (door handle): the hand this close to the handle's arc and height
HANDLE_CLOSED = 0.35       # grasp (door handle): the fingers closed this far (fraction open) are on its post
PUSH_READY_M = 0.008       # close to (push): the hand this close to its start behind the object (in line with
                           # its centre: pushed off-centre, a thin object spins away instead of sliding)
PUSH_STANDOFF_M = 0.045    # the start is this far behind the object's side (where a push begins)
PUSHED_M = 0.01            # the push has begun once the object moved this far the pushed way
CARRY_LIFT_M = 0.07        # move up (carry): the object's bottom this far above the table ...
CARRY_CLEAR_M = 0.03       # ... and above every other object's top
BESIDE_M = 0.10            # close to B: once lowered, the held object within this of B; while carried, ...
BESIDE_GAP_M = 0.012       # ... above the spot where it stands beside B, footprints this far apart, ...
AT_SPOT_M = 0.005          # ... to within this
ON_TABLE_M = 0.015         # an object's centre within this of its resting height stands on the table
PUSH_DIRS = {"front": np.array([1.0, 0.0]), "back": np.array([-1.0, 0.0]), "left": np.array([0.0, 1.0]),
             "right": np.array([0.0, -1.0])}
DOOR_OPEN_DEG, DOOR_CLOSED_DEG = 80.0, 10.0
DOOR_START_OPEN_DEG = 88.0  # "close the door" presupposes an open door: about square to the cabinet


class ProgressTracker:
    """Which primitive of a plan is current, from observations: scanning the plan backwards, the first
    primitive whose completion is observed marks everything before it done (as the env's own progress checks
    do, but from the robot state and object positions only). It remembers where objects started and the door
    angle it last saw the hand move it to."""

    def __init__(self, task: TaskPlan):
        self.task = task
        self.plan = list(task.plan)
        self.start: dict[str, np.ndarray] = {}
        self.door_deg: float | None = None
        self.knock = task.skill in skills.SKILLS and skills.get(task.skill).push_high

    # -- geometry from the catalogue (how big an object is, where a hand holds it): no simulator state
    @staticmethod
    def _spec(name: str):
        return catalogue.BY_NAME.get(name)

    def _rest_z(self, name: str) -> float:
        spec = self._spec(name)
        return scene.TABLE_TOP + (spec.height / 2 if spec else 0.06)

    def _grip_point(self, name: str, pos: np.ndarray) -> np.ndarray:
        spec = self._spec(name)
        if spec is None:
            return pos
        return np.array([pos[0], pos[1], pos[2] - spec.height / 2 + grasp_geometry.grasp_height(spec)])

    def _held(self, name: str, hand: np.ndarray, opening: float, pos: np.ndarray) -> bool:
        """The fingers are closed to about the object's width, with the object between them."""
        spec = self._spec(name)
        width = spec.grip_width if spec else 0.06
        gap = opening * FINGER_GAP_M
        at = np.linalg.norm((self._grip_point(name, pos) - hand)) < 0.035
        return bool(at and gap < width + HOLD_SLACK and gap > width - 0.02)

    def _beside(self, a: str, b: str) -> float:
        """Centre distance of A set down beside B: their footprints plus a small gap (at least 7.5 cm)."""
        ra = self._spec(a).footprint_radius if self._spec(a) else 0.04
        rb = self._spec(b).footprint_radius if self._spec(b) else 0.04
        return max(0.075, ra + rb + BESIDE_GAP_M)

    def _carried_high(self, name: str, pos: np.ndarray, objects: dict[str, np.ndarray]) -> bool:
        spec = self._spec(name)
        h = spec.height if spec else 0.12
        bottom = pos[2] - h / 2 - scene.TABLE_TOP
        tops = [p[2] + (self._spec(n).height / 2 if self._spec(n) else 0.06) for n, p in objects.items() if n != name]
        carried = float(np.linalg.norm((pos - self.start.get(name, pos))[:2])) > 0.02
        need = max(CARRY_LIFT_M, max(tops, default=0.0) + CARRY_CLEAR_M) - (0.02 if carried else 0.0)
        return bool(bottom >= need)

    def _push_start(self, name: str, pos: np.ndarray, direction: str) -> np.ndarray:
        """Where a hand waits to push: behind the object w.r.t. the push, low (it slides) or near its top
        (a knock: it tips)."""
        spec = self._spec(name)
        h = spec.height if spec else 0.12
        r = spec.footprint_radius if spec else 0.04
        bottom = pos[2] - h / 2
        z = bottom + (0.85 * h if self.knock else max(grasp_geometry.PAD_CLEARANCE + 0.006, min(0.03, 0.5 * h)))
        xy = pos[:2] - PUSH_DIRS[direction] * (r + PUSH_STANDOFF_M)
        return np.array([xy[0], xy[1], z])

    def _behind(self, name: str, pos: np.ndarray, hand: np.ndarray, direction: str) -> bool:
        d = PUSH_DIRS[direction]
        moved = float((pos - self.start.get(name, pos))[:2] @ d) > PUSHED_M
        tipped = pos[2] < self._rest_z(name) - 0.01
        pushing = moved or tipped
        tol = 0.025 if pushing else PUSH_READY_M
        rel = hand - self._push_start(name, pos, direction)
        along, across = float(rel[:2] @ d), float(abs(rel[0] * d[1] - rel[1] * d[0]))
        rise = (0.3 * max(along, 0.0) + (0.1 if pushing else 0.0)) if self.knock else 0.0
        return bool(-tol < along < PUSH_STANDOFF_M + 0.025 and across < tol and -tol < rel[2] < tol + rise)

    @staticmethod
    def _handle(angle_rad: float) -> np.ndarray:
        hx, hy = scene.HANDLE_OFFSET
        c, s = np.cos(angle_rad), np.sin(angle_rad)
        return np.array([scene.CAB_FRONT_X + c * hx - s * hy, scene.CAB_HINGE_Y + s * hx + c * hy,
                         scene.HANDLE_TOP - 0.025])

    def _door_angle_at(self, hand: np.ndarray) -> float:
        """The door angle (degrees) whose handle is where the hand is: the hand holding the handle turns the door."""
        rel = hand[:2] - np.array([scene.CAB_FRONT_X, scene.CAB_HINGE_Y])
        hx, hy = scene.HANDLE_OFFSET
        raw = float(np.degrees(np.arctan2(rel[1], rel[0]) - np.arctan2(hy, hx)))
        return (raw + 180.0) % 360.0 - 180.0

    def _at_handle(self, hand: np.ndarray) -> bool:
        """On the handle's arc around the hinge at the handle's height, where a door closed or open would put it."""
        rel = hand[:2] - np.array([scene.CAB_FRONT_X, scene.CAB_HINGE_Y])
        radius = float(np.hypot(*scene.HANDLE_OFFSET))
        off_arc = abs(float(np.linalg.norm(rel)) - radius)
        off_height = abs(hand[2] - (scene.HANDLE_TOP - 0.025))
        angle = self._door_angle_at(hand)
        return bool(np.hypot(off_arc, off_height) < AT_HANDLE_M and -15.0 < angle < 110.0)

    # -- completion of one primitive, observed
    def _done(self, i: int, hand: np.ndarray, opening: float, objects: dict[str, np.ndarray]) -> bool:
        p, task = self.plan[i], self.task
        last = i == len(self.plan) - 1
        if last:
            return False   # the last primitive stays current to the end: the skill's success is not observed here
        tpos = objects.get(task.target)
        if p.target == "door handle" or p.target == "door":
            closing = any(q.name == "close" for q in self.plan)
            if p.name == "close to":
                return self._at_handle(hand) or self._door_moved(closing)
            if p.name == "grasp":
                return (self._at_handle(hand) and opening < HANDLE_CLOSED) or self._door_moved(closing)
            if p.name in ("open", "close"):
                angle = self.door_deg
                if angle is None:
                    return False
                return angle > DOOR_OPEN_DEG if p.name == "open" else angle < DOOR_CLOSED_DEG
            return False
        if tpos is None:
            return False
        held = self._held(task.target, hand, opening, tpos)
        if p.name == "close to":
            push = next((q for q in self.plan if q.name == "push"), None)
            if p.target == task.second and task.second in objects:
                # carried over B's side: A held where it would stand beside B, footprints a finger apart
                gap = float(np.linalg.norm((tpos - objects[task.second])[:2]))
                lowered = not self._carried_high(task.target, tpos, objects)
                return held and gap < (BESIDE_M if lowered else self._beside(task.target, task.second) + AT_SPOT_M)
            if push is not None and not any(q.name == "grasp" for q in self.plan):
                return self._behind(p.target, objects.get(p.target, tpos), hand, push.direction)
            return held or bool(np.linalg.norm(hand - self._grip_point(p.target, tpos)) < AT_OBJECT_M)
        if p.name == "grasp":
            return held
        if p.name == "move up":
            if task.skill == "move_near" or any(q.name == "close to" and q.target == task.second
                                                for q in self.plan if task.second):
                return held and self._carried_high(task.target, tpos, objects)
            return held and tpos[2] - self._rest_z(task.target) >= 0.10
        if p.name == "push":      # in a new task, pushing the held object: it moved 10 cm that way
            return float((tpos - self.start.get(task.target, tpos))[:2] @ PUSH_DIRS[p.direction]) >= 0.10
        if p.name == "move down":
            near_b = task.second is None or task.second not in objects or float(
                np.linalg.norm((tpos - objects[task.second])[:2])) < BESIDE_M
            return held and tpos[2] < self._rest_z(task.target) + ON_TABLE_M and near_b
        if p.name == "release":
            return tpos[2] < self._rest_z(task.target) + ON_TABLE_M and not held and opening > 0.9
        return False

    def _door_moved(self, closing: bool) -> bool:
        """The door has swung from where it started (so the hand got there and took hold)."""
        if self.door_deg is None:
            return False
        return self.door_deg < 75.0 if closing else self.door_deg > 15.0

    def update(self, state: np.ndarray, objects: Sequence[dict]) -> int:
        """The index of the current primitive after this observation (state: the env's 7-vector; objects: its
        `info["objects"]`). Call once per step, in order: the tracker remembers what it has seen."""
        hand = np.asarray(state[:3], float)
        opening = float(state[6])
        pos = {str(o["name"]): np.asarray(o["position"], float) for o in objects}
        for n, p in pos.items():
            self.start.setdefault(n, p.copy())
        if any(q.target in ("door", "door handle") for q in self.plan):
            # The door's angle is not observed. It starts as the instruction presupposes (closed to be opened,
            # open to be closed) and then moves only with the hand that holds its handle: follow the hand while
            # the fingers are closed on the handle's arc around the hinge.
            if self.door_deg is None:
                self.door_deg = 0.0 if any(q.name == "open" for q in self.plan) else DOOR_START_OPEN_DEG
            from_hinge = float(np.linalg.norm(hand[:2] - np.array([scene.CAB_FRONT_X, scene.CAB_HINGE_Y])))
            if opening < 0.9 and abs(from_hinge - float(np.hypot(*scene.HANDLE_OFFSET))) < 0.03:
                self.door_deg = self._door_angle_at(hand)
        for i in range(len(self.plan) - 1, -1, -1):
            if self._done(i, hand, opening, pos):
                return min(i + 1, len(self.plan) - 1)
        return 0


# ------------------------------------------------------------------------------------------ the parser
class GroundedParser(PrimitiveParser):
    """Grounds the instruction on the object list (perfect perception) and tracks the plan from the robot
    state; never reads the simulator's progress. `parse` reads `obs.instruction`, `obs.objects`, `obs.state`
    and `obs.history` only."""

    name = "grounded"
    privileged = False

    def reset(self) -> None:
        super().reset()
        self.reading: Reading | None = None
        self.tracker: ProgressTracker | None = None
        self._error: str | None = None

    def resolve_target(self, instruction: str, objects: list[dict]) -> str:
        """The object the instruction refers to ("door" for the door skills); raises NoMatchingObject."""
        return ground(instruction, objects)[1].target

    def plan_for(self, instruction: str, objects: list[dict]) -> TaskPlan:
        """The skill, objects and primitive plan the instruction asks for; raises NoMatchingObject."""
        return ground(instruction, objects)[1]

    def parse(self, obs: Observation) -> Parse:
        # the plan is made once per episode, at its first observation (the objects as they stood then)
        if self.task is None and self._error is None:
            try:
                self.reading, self.task = ground(obs.instruction, obs.objects)
            except NoMatchingObject as e:
                self._error = str(e)
            else:
                self.tracker = ProgressTracker(self.task)
        if self.task is None:
            return Parse(None, None, None, True, f"no matching object: {self._error}")
        if obs.state is None:
            return Parse(self.task.plan[0], self.task, 0, False, "no robot state: the plan's first primitive")
        index = self.tracker.update(np.asarray(obs.state, float), obs.objects)
        return Parse(self.task.plan[index], self.task, index, False, self.reading.note if self.reading else "")


__all__ = ["GroundedParser", "ProgressTracker", "Reading", "read", "ground", "chunk", "NEW_TASK"]
