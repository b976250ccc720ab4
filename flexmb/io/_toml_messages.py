"""Scene files, messages in the file's terms: where an entry or field is in the text (line
numbers of tables and keys), the problems of one reading (:class:`Problems`), and validation
messages of the scene (``"body 'arm': field 'inertia' is ..."``) translated to the file's entries
and fields (``"line 12: bodies[1].inertia (body 'arm'): ..."``)."""

from __future__ import annotations

import re

from ..control import PROFILES


def path_str(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


_KEY_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_HEADER = re.compile(r"^\s*(\[\[?)\s*(" + _KEY_PART + r"(?:\s*\.\s*" + _KEY_PART + r")*)\s*\]\]?\s*(#.*)?$")


def _split_key(s):
    """Parts of a dotted TOML key (bare or quoted parts)."""
    return [m.group(1) if m.group(1) is not None else (m.group(2) if m.group(2) is not None else m.group(3))
            for m in re.finditer(r'\s*(?:"((?:[^"\\]|\\.)*)"|\'([^\']*)\'|([A-Za-z0-9_-]+))\s*(?:\.|$)', s)]


class _Locator:
    """Line numbers of tables and keys in the text (for messages); None where not found."""

    def __init__(self, text):
        self.lines = text.splitlines()
        self.sections = [((), 0)]  # (resolved path, line index of the header)
        counts: dict[tuple, int] = {}
        for n, line in enumerate(self.lines):
            m = _HEADER.match(line)
            if not m:
                continue
            parts = _split_key(m.group(2))
            resolved = []
            for i, p in enumerate(parts):
                resolved.append(p)
                key = tuple(parts[:i + 1])
                is_last = i == len(parts) - 1
                if m.group(1) == "[[" and is_last:
                    counts[key] = counts.get(key, -1) + 1
                    resolved.append(counts[key])
                elif key in counts:
                    resolved.append(counts[key])
            self.sections.append((tuple(resolved), n))

    def line(self, path):
        path = tuple(path)
        best, at = None, None
        for k, (sec, n) in enumerate(self.sections):
            if len(sec) <= len(path) and path[:len(sec)] == sec and (best is None or len(sec) >= len(best)):
                best, at = sec, k
        if best is None:
            return None
        start = self.sections[at][1]
        end = self.sections[at + 1][1] if at + 1 < len(self.sections) else len(self.lines)
        rest = path[len(best):]
        if rest and isinstance(rest[0], str):
            pat = re.compile(r"^\s*(?:" + re.escape(rest[0]) + r'|"' + re.escape(rest[0]) + r'")\s*[=.]')
            for n in range(start + (1 if best else 0), end):
                if pat.match(self.lines[n]):
                    return n + 1
        return start + 1 if best else None


_OWNER = re.compile(r"^(?:cut joint|joint|body|JointPD on joint) '[^']*': |^(?:gravity|manoeuvre|Controller|state|"
                    + "|".join(PROFILES) + r"): ")
_FIELD = re.compile(r"^fields? '([A-Za-z_0-9]+)'((?:\s?\[[^\]]*\])*)(?::\s*|\s+)(.*)$", re.S)
_NAMED = re.compile(r"^(point|prescribed) '([^']*)'(?::\s*|\s+)(.*)$", re.S)


def split_message(msg):
    """``(field path, rest)`` of a validation message (field path () when it names no field):
    ``"body 'arm': field 'inertia' is not ..."`` -> ``(("inertia",), "not ...")``."""
    body = _OWNER.sub("", msg, count=1)
    m = _FIELD.match(body)
    if m and not body.startswith("fields "):
        sub = [s.strip().strip("[]").strip("'\"") for s in re.findall(r"\[[^\]]*\]", m.group(2))]
        path = (m.group(1),) + tuple(int(s) if s.isdigit() else s for s in sub)
        rest = m.group(3)
    else:
        m = _NAMED.match(body)
        if not m:
            return (), body
        path, rest = ("points" if m.group(1) == "point" else "prescribed", m.group(2)), m.group(3)
    if rest.startswith("is "):
        rest = rest[3:]
    return path, rest


class Problems:
    """The problems of one reading of ``text``, each a message with its line, entry and field."""

    def __init__(self, text):
        self.items: list[str] = []
        self.locator = _Locator(text) if text is not None else None

    def add(self, path, msg, label=None):
        path = tuple(path)
        line = self.locator.line(path) if self.locator is not None else None
        head = f"line {line}: " if line else ""
        self.items.append(f"{head}{path_str(path)}{f' ({label})' if label else ''}: {msg}")

    def add_error(self, entry, err, label=None, rename=None):
        """A :class:`SceneError` from validating the object of ``entry`` (its fields renamed
        by ``rename``)."""
        path, rest = split_message(str(err))
        if path and rename and path[0] in rename:
            path = (rename[path[0]],) + path[1:]
        self.add(tuple(entry) + path, rest, label)



def _entry_maps(doc):
    """``{(kind, name): entry path}`` of the document's bodies, joints and cuts."""
    out = {}
    for key, kind in (("bodies", "body"), ("joints", "joint"), ("cuts", "cut joint")):
        for i, t in enumerate(doc.get(key, []) if isinstance(doc.get(key), list) else []):
            if isinstance(t, dict) and isinstance(t.get("name"), str):
                out.setdefault((kind, t["name"]), (key, i))
                if kind == "cut joint":
                    out.setdefault(("joint", t["name"]), (key, i))
    return out


def scene_message(msg, doc, problems: Problems):
    """A message of the scene's validation or compilation in the file's terms: the first body,
    joint or cut it names becomes the entry (and its field, where the message has one)."""
    maps = _entry_maps(doc)
    if msg.startswith(("gravity: ", "manoeuvre: ")):
        path, rest = split_message(msg)
        entry = (msg.split(":", 1)[0],) + path
        line = problems.locator.line(entry) if problems.locator else None
        return f"{f'line {line}: ' if line else ''}{path_str(entry)}: {rest}"
    m = re.match(r"^(cut joint|joint|body) '([^']*)'", msg)
    if m and (m.group(1), m.group(2)) in maps:
        entry = maps[(m.group(1), m.group(2))]
        path, rest = split_message(msg) if msg[m.end():].startswith(": ") else ((), msg)
        if m.group(1) == "cut joint" and path and path[0] in ("position", "orientation"):
            path = ("child_" + path[0],) + path[1:]
        label = f"{m.group(1)} '{m.group(2)}'"
        line = problems.locator.line(entry + path) if problems.locator else None
        return f"{f'line {line}: ' if line else ''}{path_str(entry + path)} ({label}): {rest}"
    for kind, name in re.findall(r"(cut joint|joint|body) '([^']*)'", msg):
        if (kind, name) in maps:
            entry = maps[(kind, name)]
            line = problems.locator.line(entry) if problems.locator else None
            return f"{f'line {line}: ' if line else ''}{path_str(entry)} ({kind} '{name}'): {msg}"
    return msg


def describe(v):
    """A TOML value as a message says it: ``the string 'x'``, ``a table``, ``an array``..."""
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an array"
    return f"{type(v).__name__} {v!r}"

