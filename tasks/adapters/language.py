"""Stage 1 (`narration` backend), the language half: verb and object lemmas and instruction text from a
narration, and the candidate filters of the original EgoScaler (non-manipulation verbs, no object).

A small rule-based English parser is enough for narration style ("C picks up the knife from the table"):
narrations are short, present tense, third person, subject first.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

# verbs that describe no object manipulation (the original's list, plus their near synonyms)
NON_MANIPULATION_VERBS = frozenset(
    "walk run sit stand watch look read listen talk speak stare glance observe wait nod smile laugh think "
    "say ask answer point".split()
)
IRREGULAR = {"does": "do", "has": "have", "goes": "go", "is": "be", "puts": "put", "cuts": "cut", "sets": "set",
             "shuts": "shut", "lets": "let", "hits": "hit"}
PARTICLES = frozenset("up down out off on in over away back aside around".split())
DETERMINERS = frozenset("a an the some his her their its my your another this that these those two three few "
                        "several any one".split())
PREPOSITIONS = frozenset("from on onto in into with to at of over under inside across towards toward for using "
                         "near by off beside behind through and while then above below beneath along around next against".split())
ADVERBS = frozenset("closer further again slowly quickly together apart back forward here there".split())
SUBJECTS = re.compile(r"^\s*(#\s*c\s+)?(c|the camera wearer|camera wearer|he|she|they|i)\s+", re.IGNORECASE)


@dataclass(frozen=True)
class Parsed:
    verb: str | None
    object: str | None
    instruction: str | None


def lemmatize_verb(word: str) -> str:
    w = word.lower()
    if w in IRREGULAR:
        return IRREGULAR[w]
    if w.endswith("ies") and len(w) > 4:
        return w[:-3] + "y"
    if re.search(r"(ss|sh|ch|x|z|o)es$", w):
        return w[:-2]
    if w.endswith("s") and not w.endswith("ss") and len(w) > 3:
        return w[:-1]
    return w


def _ends_noun_phrase(word: str) -> bool:
    return word in PREPOSITIONS or word in PARTICLES or word in ADVERBS or (word.endswith("ly") and len(word) > 4)


def strip_subject(text: str) -> str:
    text = re.sub(r"#\s*(unsure|summary)\b", "", text, flags=re.IGNORECASE)
    text = SUBJECTS.sub("", text.strip())
    return re.sub(r"\s+", " ", text).strip(" .")


def parse_narration(text: str) -> Parsed:
    """'#C C picks up the cutting board from the counter.' -> (pick, cutting board, 'pick up the cutting board
    from the counter')."""
    body = strip_subject(text or "")
    words = body.split()
    if not words:
        return Parsed(None, None, None)
    verb = lemmatize_verb(words[0])
    rest = [w.strip(",.;").lower() for w in words[1:]]
    i = 0
    while i < len(rest) and rest[i] in PARTICLES:
        i += 1
    while i < len(rest) and rest[i] in DETERMINERS:
        i += 1
    noun = []
    while i < len(rest) and not _ends_noun_phrase(rest[i]):
        noun.append(rest[i])
        i += 1
    obj = " ".join(noun) or None
    instruction = " ".join([verb, *words[1:]]).rstrip(" .")
    return Parsed(verb, obj, instruction)


def manipulation_reject(verb: str | None, obj: str | None) -> str | None:
    """The candidate filter's reason, or None when the narration describes an object manipulation."""
    if not verb:
        return "no_verb"
    if verb in NON_MANIPULATION_VERBS:
        return "non_manipulation_verb"
    if not obj:
        return "no_object"
    return None
