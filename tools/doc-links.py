#!/usr/bin/env python3
"""Finds broken relative links in the repository's markdown files.

    tools/doc-links.py [FILE.md...]   # default: every tracked *.md (`git ls-files '*.md'`)

For every link `[text](target)`, image `![alt](target)` and reference definition
`[name]: target` outside code, a relative target must exist in the work tree (a file or a
folder; a leading `/` is the repository's root, as on GitHub). A `#anchor` on a markdown
target (or a bare `#anchor`, the file itself) must name one of its headings, slugged as
GitHub does: the heading's text without markup, lowercased, every character dropped that
is not a letter, a mark, a decimal digit, `_`, `-` or a space (any script), each space a
hyphen, repeats numbered `-1`, `-2`; `<a name=...>`/`id=...` anchors count too. Anchors on
other files (`.rs#L10`) are not checked. http(s), mailto and other scheme links are skipped.

Prints `file:line: target (why)` for each broken link; exits 1 if any. Reads text only.
"""

import re
import subprocess
import sys
import unicodedata
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parent.parent
FENCE = re.compile(r"^\s*(```+|~~~+)")
HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
HTML_ANCHOR = re.compile(r"<a\s[^>]*\b(?:name|id)\s*=\s*[\"']([^\"']+)[\"']", re.I)
REF_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)")
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def slug(text: str) -> str:
    """GitHub's heading id for a heading's rendered text (github-slugger's rule)."""
    keep = []
    for ch in text.lower():
        cat = unicodedata.category(ch)
        if ch in " -_" or cat[0] in "LM" or cat == "Nd":
            keep.append(ch)
    return "".join(keep).replace(" ", "-")


def rendered(heading: str) -> str:
    """A heading's text as GitHub renders it: links and images by their text, no tags."""
    heading = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    heading = re.sub(r"<[^>]+>", "", heading)
    return heading.replace("`", "")


def blank_code_spans(text: str) -> str:
    """Inline code (which may run over lines of one paragraph) replaced by spaces."""
    def blank(m):
        return re.sub(r"[^\n]", " ", m.group(0))
    return re.sub(r"(`+)(?:(?!\n\s*\n).)+?\1", blank, text, flags=re.S)


def prose_lines(path: Path):
    """The file's lines with fenced code blocks emptied (line numbers kept)."""
    lines = path.read_text(encoding="utf-8").split("\n")
    out, fence = [], None
    for line in lines:
        m = FENCE.match(line)
        if fence:
            if m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence):
                fence = None
            out.append("")
        elif m:
            fence = m.group(1)
            out.append("")
        else:
            out.append(line)
    return out


_anchors = {}


def anchors(path: Path) -> set:
    if path not in _anchors:
        found, seen = set(), {}
        for line in prose_lines(path):
            found.update(a.lower() for a in HTML_ANCHOR.findall(line))
            m = HEADING.match(line)
            if not m:
                continue
            base = slug(rendered(m.group(2)))
            n = seen.get(base, 0)
            seen[base] = n + 1
            found.add(base if n == 0 else f"{base}-{n}")
        _anchors[path] = found
    return _anchors[path]


def targets(text: str):
    """(offset, target) of every inline link in text; nested parentheses allowed."""
    for m in re.finditer(r"\]\(", text):
        i = m.end()
        while i < len(text) and text[i] in " \t":
            i += 1
        if i < len(text) and text[i] == "<":
            j = text.find(">", i)
            if j < 0:
                continue
            yield m.start(), text[i + 1:j]
            continue
        depth, j = 0, i
        while j < len(text) and not text[j].isspace():
            if text[j] == "(":
                depth += 1
            elif text[j] == ")":
                if depth == 0:
                    break
                depth -= 1
            j += 1
        if j > i:
            yield m.start(), text[i:j]


def shown(path: Path) -> str:
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        return str(path)


def check(md: Path, problems: list):
    lines = prose_lines(md)
    text = blank_code_spans("\n".join(lines))
    found = list(targets(text))
    for m in re.finditer(r"^.*$", text, re.M):
        ref = REF_DEF.match(m.group(0))
        if ref:
            found.append((m.start(), ref.group(1).strip("<>")))
    for offset, target in found:
        line_no = text.count("\n", 0, offset) + 1
        if SCHEME.match(target):
            continue
        path_part, _, anchor = target.partition("#")
        path_part = unquote(path_part)
        if not path_part:
            dest = md
        elif path_part.startswith("/"):
            dest = ROOT / path_part.lstrip("/")
        else:
            dest = md.parent / path_part
        where = f"{shown(md)}:{line_no}: {target}"
        if not dest.exists():
            problems.append(f"{where} (no such file)")
        elif anchor and dest.is_file() and dest.suffix == ".md":
            if unquote(anchor).lower() not in anchors(dest):
                problems.append(f"{where} (no such heading in {shown(dest)})")


def main(argv):
    if argv:
        files = [Path(a).resolve() for a in argv]
    else:
        out = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout
        files = [ROOT / f for f in out.split("\n") if f]
    problems = []
    for md in files:
        if md.exists():
            check(md, problems)
    for p in problems:
        print(p)
    print(f"{len(files)} markdown files, {len(problems)} broken links", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
