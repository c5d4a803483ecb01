"""Verbs, the motion each one produces, and narration phrasing in each dataset's own style.

Every verb maps to one motion primitive of `motion.py`, so that a narration always describes what the rendered
hand does with the object. Third-person forms serve Ego4D (`#C C moves ...`) and Ego-Exo4D (`C moves ...`),
base forms HD-EPIC (imperative) and Nymeria (first person).
"""
from __future__ import annotations

from dataclasses import dataclass

MOTIONS = ("transfer", "slide", "lift", "rotate", "flip", "tilt", "shake")


@dataclass(frozen=True)
class Verb:
    lemma: str
    motion: str
    third_person: str  # "picks up"
    base: str  # "pick up"
    tails: tuple[str, ...]  # completions; {side} and {other} are filled from the scene
    containers_only: bool = False
    rigid_flip: bool = False  # flipping a container would spill it: such verbs skip containers


VERBS: tuple[Verb, ...] = (
    Verb("move", "transfer", "moves", "move", (" to the {side} of the table", " across the table", "")),
    Verb("place", "transfer", "places", "place", (" on the table", " near the {other}", " beside the {other}")),
    Verb("put", "transfer", "puts", "put", (" down on the table", " beside the {other}", " next to the {other}")),
    Verb("transfer", "transfer", "transfers", "transfer", (" to the {side} of the table",)),
    Verb("carry", "transfer", "carries", "carry", (" across the table", " to the {side}")),
    Verb("relocate", "transfer", "relocates", "relocate", (" on the table",)),
    Verb("set", "transfer", "sets", "set", (" down near the {other}",)),
    Verb("reposition", "transfer", "repositions", "reposition", (" on the table", " next to the {other}")),
    Verb("shift", "slide", "shifts", "shift", (" slightly", " to the {side}")),
    Verb("slide", "slide", "slides", "slide", (" across the table", " towards the {other}")),
    Verb("push", "slide", "pushes", "push", (" away", " towards the {other}")),
    Verb("pull", "slide", "pulls", "pull", (" closer", " towards the edge of the table")),
    Verb("drag", "slide", "drags", "drag", (" across the table",)),
    Verb("adjust", "slide", "adjusts", "adjust", (" on the table", "")),
    Verb("lift", "lift", "lifts", "lift", ("", " from the table")),
    Verb("raise", "lift", "raises", "raise", ("", " above the table")),
    Verb("pick", "lift", "picks up", "pick up", (" from the table", "")),
    Verb("examine", "lift", "examines", "examine", ("", " in the hand")),
    Verb("rotate", "rotate", "rotates", "rotate", ("", " on the table")),
    Verb("turn", "rotate", "turns", "turn", (" around", "")),
    Verb("spin", "rotate", "spins", "spin", ("",)),
    Verb("twist", "rotate", "twists", "twist", ("",)),
    Verb("flip", "flip", "flips", "flip", (" over",), rigid_flip=True),
    Verb("tilt", "tilt", "tilts", "tilt", ("", " to the {side}")),
    Verb("pour", "tilt", "pours from", "pour from", ("",), containers_only=True),
    Verb("empty", "tilt", "empties", "empty", (" over the table",), containers_only=True),
    Verb("shake", "shake", "shakes", "shake", ("", " gently")),
)

VERB_BY_LEMMA = {v.lemma: v for v in VERBS}


def verbs_for(motion: str, is_container: bool) -> list[Verb]:
    return [
        v
        for v in VERBS
        if v.motion == motion and (is_container or not v.containers_only) and not (is_container and v.rigid_flip)
    ]


def phrase(verb: Verb, obj: str, tail: str, person: str, hand: str) -> str:
    """One narration sentence. person: ego4d | egoexo4d | hdepic | nymeria (their narration styles)."""
    if person == "ego4d":
        return f"#C C {verb.third_person} the {obj}{tail}"
    if person == "egoexo4d":
        return f"C {verb.third_person} the {obj}{tail} with his {hand} hand."
    if person == "hdepic":
        return f"{verb.base.capitalize()} the {obj}{tail} with the {hand} hand"
    if person == "nymeria":
        return f"I {verb.base} the {obj}{tail} with my {hand} hand."
    raise ValueError(person)
