#!/usr/bin/env python3
"""Finds import circles between the modules of each crate of the workspace.

    tools/import-cycles.py [CRATE_SRC_DIR...]   # default: every crate's src/ in the workspace

A node is a module (one file: `a/b.rs` or `a/b/mod.rs` is `a::b`). Module A depends on module B
when A's code (outside its `#[cfg(test)]` tail) names an item of B by path: `use crate::b::X`,
`use super::X`, `crate::b::f(...)`, `child::f(...)`, brace groups included. A child naming an item of its parent
is a dependency like any other, so `rl/ppo.rs` using `super::Transfer` defined in `rl/mod.rs`
while `rl/mod.rs` uses `ppo::Ppo` is a circle; a child that only adds `impl` blocks to its parent's type (one type's methods
split over files) is not. `pub use` re-exports are followed to the module
that defines the item, so `crate::Board` (re-exported by lib.rs from `board`) counts as `board`.

Prints each crate's module count and edge count, then every circle (a strongly connected
component of more than one module, with one cycle through it spelled out); exits 1 if any.
Reads text only (no rustc); macros and `#[path]` are not followed.
"""

import re
import sys
from pathlib import Path

USE = re.compile(r"^\s*(pub(\([^)]*\))?\s+)?use\s+([^;]+);", re.M)
INLINE = re.compile(r"(?<![A-Za-z0-9_:])([A-Za-z_][A-Za-z0-9_]*(?:::[A-Za-z_][A-Za-z0-9_]*)+)")


def module_of(src: Path, f: Path) -> tuple:
    rel = f.relative_to(src).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return tuple(parts)


def expand(tree: str) -> list:
    """`a::{b, c::{d, e}}` -> [a::b, a::c::d, a::c::e] (`as` renames dropped)."""
    tree = re.sub(r"\s+as\s+\w+", "", tree)
    tree = re.sub(r"\s+", "", tree)
    out = []

    def walk(prefix: str, t: str):
        depth, start, items = 0, 0, []
        i = t.find("{")
        if i < 0:
            out.append(prefix + t)
            return
        head, body = t[:i], t[i + 1 : t.rindex("}")]
        for j, ch in enumerate(body):
            if ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
            elif ch == "," and depth == 0:
                items.append(body[start:j])
                start = j + 1
        items.append(body[start:])
        for it in items:
            if it:
                walk(prefix + head, it)

    walk("", tree)
    return [p for p in out if p]


def strip(text: str) -> str:
    """Code without comments, string and char literals, and the trailing `#[cfg(test)]` module."""
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            i = text.find("\n", i)
            i = n if i < 0 else i
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            i = n if j < 0 else j + 2
        elif c == "r" and re.match(r'r#*"', text[i:]) and not (i and (text[i - 1].isalnum() or text[i - 1] == "_")):
            hashes = re.match(r'r(#*)"', text[i:]).group(1)
            j = text.find('"' + hashes, i + 2 + len(hashes))
            out.append('""')
            i = n if j < 0 else j + 1 + len(hashes)
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append('""')
            i = j + 1
        elif c == "'" and re.match(r"'(\\.[^']*|[^'\\])'", text[i:]):
            i += re.match(r"'(\\.[^']*|[^'\\])'", text[i:]).end()
            out.append("' '")
        else:
            out.append(c)
            i += 1
    text = "".join(out)
    m = re.search(r"#\[cfg\(test\)\]\s*(pub(\([^)]*\))?\s+)?mod\s+\w+\s*\{", text)
    return text[: m.start()] if m else text


def resolve(path: str, here: tuple, modules: set, reexports: dict) -> tuple:
    segs = path.split("::")
    if segs[0] == "crate":
        base, rest = (), segs[1:]
    elif segs[0] == "self":
        base, rest = here, segs[1:]
    elif segs[0] == "super":
        base, rest = here, segs
        while rest and rest[0] == "super":
            base, rest = base[:-1], rest[1:]
    else:  # a child module of `here` named directly (`use step::X` in mod.rs)
        if here + (segs[0],) not in modules:
            return None
        base, rest = here, segs
    mod = base
    for s in rest:
        if mod + (s,) in modules:
            mod = mod + (s,)
        else:
            # an item of `mod`: follow a re-export of that name
            seen = set()
            while (mod, s) in reexports and (mod, s) not in seen:
                seen.add((mod, s))
                mod = reexports[(mod, s)]
            break
    return mod


def crate_graph(src: Path, files=None):
    files = sorted(files if files is not None else src.rglob("*.rs"))
    mods = {module_of(src, f): f for f in files}
    modules = set(mods)
    texts = {m: strip(f.read_text()) for m, f in mods.items()}
    # re-exports: (module, name) -> module the name comes from
    reexports = {}
    for m, t in texts.items():
        for u in USE.finditer(t):
            if not u.group(1):
                continue
            for p in expand(u.group(3)):
                name = p.split("::")[-1]
                target = resolve(p, m, modules, {})
                if target is not None and target != m and name != "*":
                    reexports[(m, name)] = target
    edges = {m: set() for m in modules}
    for m, t in texts.items():
        paths = []
        for u in USE.finditer(t):
            paths += expand(u.group(3))
        paths += INLINE.findall(t)
        # Types this module adds `impl` blocks to: a parent's type implemented in a child
        # file is one definition split for size, not the child importing from its parent.
        implemented = set(re.findall(r"^impl(?:<[^>]*>)?\s+(?:[\w:<>, ]+\s+for\s+)?(\w+)", t, re.M))
        names = {}
        for p in paths:
            target = resolve(p, m, modules, reexports)
            if target is not None and target != m:
                names.setdefault(target, set()).add(p.split("::")[-1])
        for target, used in names.items():
            is_parent = m[: len(target)] == target
            if is_parent and used <= implemented:
                continue
            edges[m].add(target)
    return modules, edges


def circles(modules, edges):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                strong(w)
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
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(modules):
        if v not in index:
            strong(v)
    return out


def one_cycle(comp, edges):
    comp = set(comp)
    start = min(comp)
    prev, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(edges[v] & comp):
                if w == start:
                    path = [v]
                    while prev[path[-1]] is not None:
                        path.append(prev[path[-1]])
                    return list(reversed(path)) + [start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return [start]


def name(m):
    return "::".join(m) or "crate"


def main():
    root = Path(__file__).resolve().parent.parent
    srcs = [Path(a) for a in sys.argv[1:]] or sorted(
        p.parent / "src" for p in root.glob("**/Cargo.toml") if (p.parent / "src").is_dir() and "target" not in p.parts
    )
    bad = 0
    for src in srcs:
        every = sorted(src.rglob("*.rs"))
        crates = [(src, every)]
        if (src / "lib.rs").exists() and (src / "main.rs").exists():
            # The binary is its own crate: main.rs and the module trees it declares.
            decl = re.findall(r"^\s*(?:pub\s+)?mod\s+(\w+)\s*;", strip((src / "main.rs").read_text()), re.M)
            in_bin = lambda f: f.name == "main.rs" and f.parent == src or module_of(src, f)[:1] in [(d,) for d in decl]
            crates = [(src, [f for f in every if not in_bin(f)]), (src / "main.rs", [f for f in every if in_bin(f)])]
        for label, files in crates:
            modules, edges = crate_graph(src, files)
            found = circles(modules, edges)
            n_edges = sum(len(e) for e in edges.values())
            rel = label.resolve().relative_to(root) if label.resolve().is_relative_to(root) else label
            print(f"{rel}: {len(modules)} modules, {n_edges} edges, {len(found)} circles")
            for comp in found:
                bad += 1
                print("  circle: " + " -> ".join(name(m) for m in one_cycle(comp, edges)), f"({len(comp)} modules)")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
