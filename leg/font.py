"""A small single-stroke font: each glyph is a few polylines on a 4 x 6 grid (x right, y up).

Upper-case letters, digits, space and ``- . , ! ? : + / _ ' =``; lower case is written as
upper case. Strokes are kept few, because every pen lift costs a slow vertical move.
"""

from __future__ import annotations

WIDTH, HEIGHT = 4.0, 6.0

# glyph: strokes separated by "|", points "x,y" separated by spaces
_GLYPHS = {
    "A": "0,0 2,6 4,0|1,3 3,3",
    "B": "0,0 0,6 3,6 4,5 4,4 3,3 0,3|3,3 4,2 4,1 3,0 0,0",
    "C": "4,1 3,0 1,0 0,1 0,5 1,6 3,6 4,5",
    "D": "0,0 0,6 2,6 4,4 4,2 2,0 0,0",
    "E": "4,0 0,0 0,6 4,6|0,3 3,3",
    "F": "0,0 0,6 4,6|0,3 3,3",
    "G": "4,5 3,6 1,6 0,5 0,1 1,0 3,0 4,1 4,3 2,3",
    "H": "0,0 0,6|4,0 4,6|0,3 4,3",
    "I": "1,0 3,0|2,0 2,6|1,6 3,6",
    "J": "0,1 1,0 2,0 3,1 3,6",
    "K": "0,0 0,6|4,6 0,2|1,3 4,0",
    "L": "0,6 0,0 4,0",
    "M": "0,0 0,6 2,3 4,6 4,0",
    "N": "0,0 0,6 4,0 4,6",
    "O": "1,0 0,1 0,5 1,6 3,6 4,5 4,1 3,0 1,0",
    "P": "0,0 0,6 3,6 4,5 4,4 3,3 0,3",
    "Q": "1,0 0,1 0,5 1,6 3,6 4,5 4,1 3,0 1,0|2,2 4,0",
    "R": "0,0 0,6 3,6 4,5 4,4 3,3 0,3|2,3 4,0",
    "S": "4,5 3,6 1,6 0,5 0,4 1,3 3,3 4,2 4,1 3,0 1,0 0,1",
    "T": "0,6 4,6|2,6 2,0",
    "U": "0,6 0,1 1,0 3,0 4,1 4,6",
    "V": "0,6 2,0 4,6",
    "W": "0,6 1,0 2,3 3,0 4,6",
    "X": "0,0 4,6|0,6 4,0",
    "Y": "0,6 2,3 4,6|2,3 2,0",
    "Z": "0,6 4,6 0,0 4,0",
    "0": "1,0 0,1 0,5 1,6 3,6 4,5 4,1 3,0 1,0|0,1 4,5",
    "1": "1,5 2,6 2,0|1,0 3,0",
    "2": "0,5 1,6 3,6 4,5 4,4 0,0 4,0",
    "3": "0,5 1,6 3,6 4,5 4,4 3,3 4,2 4,1 3,0 1,0 0,1|1,3 3,3",
    "4": "3,0 3,6 0,2 4,2",
    "5": "4,6 0,6 0,3 3,3 4,2 4,1 3,0 0,0",
    "6": "4,5 3,6 1,6 0,5 0,1 1,0 3,0 4,1 4,2 3,3 0,3",
    "7": "0,6 4,6 1,0",
    "8": "1,3 0,4 0,5 1,6 3,6 4,5 4,4 3,3 1,3 0,2 0,1 1,0 3,0 4,1 4,2 3,3",
    "9": "4,3 1,3 0,4 0,5 1,6 3,6 4,5 4,1 3,0 1,0",
    " ": "",
    "-": "1,3 3,3",
    "+": "1,3 3,3|2,2 2,4",
    "=": "1,2 3,2|1,4 3,4",
    "_": "0,0 4,0",
    ".": "2,0 2,0.5",
    ",": "2,1 1.5,-0.5",
    "!": "2,6 2,2|2,0 2,0.5",
    "?": "0,5 1,6 3,6 4,5 4,4 2,3 2,2|2,0 2,0.5",
    ":": "2,1 2,1.5|2,4 2,4.5",
    "/": "0,0 4,6",
    "'": "2,6 2,4.5",
}


def _parse(spec: str) -> tuple[tuple[tuple[float, float], ...], ...]:
    if not spec:
        return ()
    return tuple(
        tuple(tuple(float(c) for c in pt.split(",")) for pt in stroke.split())
        for stroke in spec.split("|")
    )


GLYPHS = {ch: _parse(spec) for ch, spec in _GLYPHS.items()}


def unsupported(text: str) -> list[str]:
    """Characters of text that the font cannot write."""
    return sorted({c for c in text.upper() if c not in GLYPHS})


def strokes(text: str) -> list[list[tuple[float, float]]]:
    """Polylines of the text in font units, glyph cells advancing by WIDTH + 1.5 along x."""
    out = []
    for i, ch in enumerate(text.upper()):
        dx = i * (WIDTH + 1.5)
        out += [[(x + dx, y) for x, y in stroke] for stroke in GLYPHS[ch]]
    return out


def advance(n_chars: int) -> float:
    """Width in font units of n characters."""
    return n_chars * (WIDTH + 1.5) - 1.5 if n_chars else 0.0
