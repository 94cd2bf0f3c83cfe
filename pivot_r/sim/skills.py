"""The 8 SeaWave skills, their one-line descriptions and success conditions (paper, appendix table)."""
from __future__ import annotations

SKILLS: tuple[str, ...] = (
    "pick", "place", "move_near", "open_door", "close_door", "push_front", "push_aside", "knock_over",
)

DESCRIPTIONS: dict[str, tuple[str, str]] = {
    # skill: (what the robot does, when it counts as a success)
    "pick": ("grasp the target object and lift it", "the object is lifted at least 10 cm above the table"),
    "place": ("put the held object down on the table", "the object stands upright on the table, released"),
    "move_near": ("grasp A and move it close to B", "A was moved and ends up less than 10 cm from B"),
    "open_door": ("open the cabinet door", "the door is opened more than 80 degrees"),
    "close_door": ("close the cabinet door", "the door is closed to less than 10 degrees"),
    "push_front": ("push the target object forward", "the object moves at least 10 cm forward"),
    "push_aside": ("push the target object to the left or right", "the object moves at least 10 cm that way"),
    "knock_over": ("knock the target object over", "the object has fallen over on the table"),
}

DOOR_SKILLS = ("open_door", "close_door")
LEVELS: tuple[int, ...] = (1, 2, 3, 4)


def check_skill(skill: str) -> str:
    if skill not in SKILLS:
        raise ValueError(f"unknown skill {skill!r}; MiniWave's skills are: {', '.join(SKILLS)}")
    return skill


def check_level(level: int) -> int:
    if level not in LEVELS:
        raise ValueError(f"unknown instruction level {level!r}; levels are 1 (verb + noun), 2 (natural language), "
                         "3 (function / intent) and 4 (appearance, location, relations)")
    return int(level)
