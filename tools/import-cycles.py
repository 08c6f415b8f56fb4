#!/usr/bin/env python3
"""Import circles between the modules of each crate of the workspace.

    tools/import-cycles.py [--no-decl] [--edges] [ROOT]

For every crate (every Cargo.toml under ROOT with src/lib.rs, src/main.rs or [[bin]]/[lib]
paths) the script builds the module tree from the `mod NAME;` declarations, one node per
source file (inline modules such as `mod tests { ... }` belong to their file), and an edge
A -> B when file A names an item or module of file B:

  - a path in a `use` statement or in code that starts with `crate::`, `super::`, `self::`
    or with a child module's name (`mlp::Act` in `rl/mod.rs`), resolved to the deepest
    module it reaches (`crate::rl::Algo` is `rl/mod.rs`, even when that file only re-exports
    it; `super::super::x` in an inline test module counts its levels);
  - a declaration: a file declaring `mod child;` depends on the child. So a submodule that
    uses an item of its parent's `mod.rs` closes a circle; `--no-decl` leaves these edges out
    (then only `use`/path edges count).

Comments, string and char literals are skipped, so doc links (`[`crate::run`]`) do not count.
Paths through other crates (`faultflow_core::…`) cannot make a circle inside one crate and are
ignored. Prints each strongly connected component of more than one file with the edges inside
it (`--edges`: every edge of the crate) and exits 1 when there is one.
"""

import os
import re
import sys
import tomllib


def strip(src):
    """The source with comments, strings and char literals replaced by spaces (same length)."""
    out = []
    i, n = 0, len(src)
    while i < n:
        c = src[i]
        if src.startswith("//", i):
            j = src.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif src.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if src.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif src.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(re.sub(r"[^\n]", " ", src[i:j]))
            i = j
        elif (m := re.match(r'b?r(#*)"', src[i:i + 260])) and (i == 0 or not (src[i - 1].isalnum() or src[i - 1] == "_")):
            end = '"' + m.group(1)
            j = src.find(end, i + m.end())
            j = n if j < 0 else j + len(end)
            out.append(re.sub(r"[^\n]", " ", src[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and src[j] != '"':
                j += 2 if src[j] == "\\" else 1
            j += 1
            out.append(re.sub(r"[^\n]", " ", src[i:j]))
            i = j
        elif c == "'":
            # A char literal ('x', '\n', '\u{1F600}') or a lifetime ('a).
            if i + 1 < n and src[i + 1] == "\\":
                j = src.find("'", i + 2)
                j = n if j < 0 else j + 1
            elif i + 2 < n and src[i + 2] == "'":
                j = i + 3
            else:
                j = i + 1
                out.append(c)
                i = j
                continue
            out.append(" " * (j - i))
            i = j
        else:
            out.append(c)
            i += 1
    return "".join(out)


def crate_roots(root):
    """(crate name, [root files]) for each crate below `root`."""
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d not in ("target", ".git", "node_modules") and not d.startswith("."))
        if "Cargo.toml" not in filenames:
            continue
        with open(os.path.join(dirpath, "Cargo.toml"), "rb") as f:
            manifest = tomllib.load(f)
        pkg = manifest.get("package")
        if not pkg:
            continue
        roots = []
        lib = manifest.get("lib", {}).get("path", "src/lib.rs")
        if os.path.exists(os.path.join(dirpath, lib)):
            roots.append(("lib", lib))
        bins = [b.get("path") for b in manifest.get("bin", []) if b.get("path")]
        if not bins and os.path.exists(os.path.join(dirpath, "src/main.rs")):
            bins = ["src/main.rs"]
        bins += [os.path.join("src/bin", f) for f in sorted(os.listdir(os.path.join(dirpath, "src/bin")))] if os.path.isdir(os.path.join(dirpath, "src/bin")) else []
        for b in dict.fromkeys(bins):
            roots.append(("bin " + os.path.splitext(os.path.basename(b))[0], b))
        for kind, r in roots:
            yield f"{pkg['name']} ({kind})", os.path.join(dirpath, r)


MOD_DECL = re.compile(r"\b(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*([;{])")
PATH_ATTR = re.compile(r"#\[path\s*=\s*\"([^\"]+)\"\]\s*(?:#\[[^\]]*\]\s*)*$")


def modules(root_file):
    """Files of the crate: {module path tuple: file}, and inline modules per file."""
    files = {(): root_file}
    inline = {}  # file -> [(start, end, [names])]
    todo = [()]
    while todo:
        mp = todo.pop()
        f = files[mp]
        with open(f, encoding="utf-8") as fh:
            raw = fh.read()
        src = strip(raw)
        # The folder of this module's children: `x.rs` and `x/mod.rs` both have theirs in x/.
        base = os.path.dirname(f)
        stem = os.path.splitext(os.path.basename(f))[0]
        if mp and stem != "mod":
            base = os.path.join(base, stem)
        spans = []
        for m in MOD_DECL.finditer(src):
            name = m.group(1)
            # A `#[path = "…"]` attribute: its string is blanked in `src`, so read the raw text.
            pm = PATH_ATTR.search(raw[max(0, m.start() - 300):m.start()])
            if m.group(2) == "{":
                depth, j = 1, m.end()
                while j < len(src) and depth:
                    depth += {"{": 1, "}": -1}.get(src[j], 0)
                    j += 1
                spans.append((m.start(), j, name))
                continue
            # Declarations inside inline modules resolve below them; rare, and not used here.
            if pm:
                child = os.path.join(os.path.dirname(f), pm.group(1))
            else:
                a, b = os.path.join(base, name + ".rs"), os.path.join(base, name, "mod.rs")
                child = a if os.path.exists(a) else b
            if not os.path.exists(child):
                continue
            files[mp + (name,)] = child
            todo.append(mp + (name,))
        inline[f] = spans
    return files, inline


def use_trees(text):
    """Flattened paths of a `use` tree: `a::{b, c::{d, e}}` -> [a::b, a::c::d, a::c::e]."""
    text = re.sub(r"\s+as\s+\w+", "", text)  # renames do not change what is imported
    text = re.sub(r"\s+", "", text)
    out = []

    def walk(prefix, s):
        depth, start, parts = 0, 0, []
        for k, ch in enumerate(s):
            if ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
            elif ch == "," and depth == 0:
                parts.append(s[start:k])
                start = k + 1
        parts.append(s[start:])
        for p in parts:
            if not p:
                continue
            if "{" in p:
                head, rest = p.split("{", 1)
                walk(prefix + [x for x in head.split("::") if x], rest[: rest.rfind("}")])
            else:
                out.append(prefix + [x for x in p.split("::") if x])

    walk([], text)
    return out


USE = re.compile(r"\buse\s+([^;]+);")
PATH = re.compile(r"(?<![\w:])((?:crate|super|self|\$crate|[a-z_]\w*)(?:\s*::\s*(?:super|\w+))+)")


def edges_of(files, inline):
    """{(from file, to file): [reasons]}."""
    mods = set(files)
    edges = {}

    def add(a, b, why):
        if a != b:
            edges.setdefault((a, b), []).append(why)

    for mp, f in files.items():
        for mp2, f2 in files.items():
            if len(mp2) == len(mp) + 1 and mp2[: len(mp)] == mp:
                add(f, f2, f"declares mod {mp2[-1]}")
        with open(f, encoding="utf-8") as fh:
            src = strip(fh.read())
        spans = inline[f]

        def scope(pos):
            names = [name for s, e, name in sorted(spans) if s <= pos < e]
            return mp + tuple(names)

        # Inline module paths of this file are valid targets too (they map to this file).
        known = mods | {scope(s0) for s0, _, _ in spans}

        def resolve(segs, here, what):
            cur = list(here)
            first = segs[0]
            if first in ("crate", "$crate"):
                cur, segs = [], segs[1:]
            elif first in ("super", "self"):
                while segs and segs[0] in ("super", "self"):
                    if segs[0] == "super":
                        if not cur:
                            return
                        cur.pop()
                    segs = segs[1:]
            else:
                # A bare first segment: a child (or inline) module of the current scope, or
                # another crate / a local name (ignored).
                if tuple(cur + [first]) not in known:
                    return
            for s in segs:
                if tuple(cur + [s]) in known:
                    cur.append(s)
                else:
                    break
            target = tuple(cur)
            while target not in mods:
                target = target[:-1]
            add(f, files[target], what)

        uses = list(USE.finditer(src))
        for m in uses:
            here = scope(m.start())
            for segs in use_trees(m.group(1)):
                if segs:
                    resolve(segs, here, "use " + "::".join(segs))
        in_use = lambda pos: any(u.start() <= pos < u.end() for u in uses)
        for m in PATH.finditer(src):
            if in_use(m.start()):
                continue
            segs = [x for x in re.split(r"\s*::\s*", m.group(1)) if x]
            resolve(segs, scope(m.start()), "path " + "::".join(segs))
    return edges


def sccs(nodes, adj):
    """Tarjan's strongly connected components."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in adj.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(comp)

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def main():
    args = [a for a in sys.argv[1:]]
    no_decl = "--no-decl" in args
    show_edges = "--edges" in args
    rest = [a for a in args if not a.startswith("--")]
    if any(a.startswith("-") and a not in ("--no-decl", "--edges") for a in args):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    root = os.path.abspath(rest[0] if rest else os.path.join(os.path.dirname(__file__), ".."))
    bad = 0
    for crate, root_file in crate_roots(root):
        files, inline = modules(root_file)
        edges = edges_of(files, inline)
        if no_decl:
            edges = {k: [w for w in v if not w.startswith("declares")] for k, v in edges.items()}
            edges = {k: v for k, v in edges.items() if v}
        adj = {}
        for a, b in edges:
            adj.setdefault(a, set()).add(b)
        rel = lambda p: os.path.relpath(p, root)
        if show_edges:
            for (a, b), why in sorted(edges.items()):
                print(f"  {rel(a)} -> {rel(b)}  ({why[0]}{', …' if len(why) > 1 else ''})")
        comps = [c for c in sccs(sorted(files.values()), adj) if len(c) > 1]
        print(f"{crate}: {len(files)} files, {len(edges)} edges, {len(comps)} circles")
        for c in comps:
            bad += 1
            cs = set(c)
            print("  circle: " + ", ".join(sorted(rel(x) for x in c)))
            for (a, b), why in sorted(edges.items()):
                if a in cs and b in cs:
                    print(f"    {rel(a)} -> {rel(b)}  ({'; '.join(sorted(set(why))[:3])})")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
