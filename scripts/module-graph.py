#!/usr/bin/env python3
"""The import graph of src/ and its cycles, between files and between top-level modules.

Every `crate::a::b` path (in `use` items and inline) and `super::x` path in a file is
an edge from that file's module to the module it names (the deepest one that is a
file); `#[cfg(test)] mod tests` blocks are left out. The top-level graph joins each
file into its first path component (`learn::train` into `learn`). Prints every cycle
(strongly connected component of more than one module) of either graph and exits 1 when
there is any: `python3 scripts/module-graph.py [--edges]`.
"""
import os, re, sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
mods = {}  # module path tuple -> file
for d, _, fs in os.walk(ROOT):
    for f in fs:
        if not f.endswith(".rs"):
            continue
        rel = os.path.relpath(os.path.join(d, f), ROOT)[:-3].split(os.sep)
        if rel == ["main"]:
            key = ("main",)
        elif rel == ["lib"]:
            key = ()
        elif rel[-1] == "mod":
            key = tuple(rel[:-1])
        else:
            key = tuple(rel)
        mods[key] = os.path.join(d, f)

def resolve(path):
    """The deepest known module that is a prefix of `path`."""
    for k in range(len(path), 0, -1):
        if tuple(path[:k]) in mods:
            return tuple(path[:k])
    return None

def strip_comments(text):
    """The code without comments, string and char literals (a small Rust lexer: raw
    strings, byte strings, escapes, char literals and lifetimes)."""
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    i += 1
        elif c == "r" and re.match(r'r#*"', text[i:]) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            hashes = re.match(r"r(#*)\"", text[i:]).group(1)
            end = text.find('"' + hashes, i + 2 + len(hashes))
            out.append('""')
            i = n if end < 0 else end + 1 + len(hashes)
        elif c == '"':
            i += 1
            while i < n and text[i] != '"':
                i += 2 if text[i] == "\\" else 1
            out.append('""')
            i += 1
        elif c == "'":
            m = re.match(r"'(\\.[^']*|[^'\\])'", text[i:])
            if m:
                out.append("' '")
                i += m.end()
            else:  # a lifetime
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)

edges = {m: set() for m in mods}
for m, f in mods.items():
    text = strip_comments(open(f).read())
    # cfg(test) modules are tests of the file, not its dependencies' users: cut them.
    cut = re.search(r"#\[cfg\(test\)\]\s*mod tests", text)
    if cut:
        text = text[: cut.start()]
    # Expand `use crate::a::{b, c::{d}}` groups into paths.
    paths = []
    for u in re.finditer(r"\buse\s+([^;]+);", text):
        body = re.sub(r"\s+", "", u.group(1))
        def expand(prefix, s):
            s = s.strip()
            if not s:
                return
            if "{" in s and s.endswith("}"):
                i = s.index("{")
                head = prefix + s[:i]
                inner = s[i + 1 : -1]
                depth, cur = 0, ""
                for ch in inner:
                    if ch == "{":
                        depth += 1
                    if ch == "}":
                        depth -= 1
                    if ch == "," and depth == 0:
                        expand(head, cur); cur = ""
                    else:
                        cur += ch
                expand(head, cur)
            else:
                paths.append(prefix + s)
        expand("", body)
    paths += re.findall(r"\b((?:crate|super|mjdrive)(?:::\w+)+)", text)
    # Paths through a child module declared here (`mod report;` ... `report::write`).
    children = re.findall(r"^\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;", open(f).read(), re.M)
    for c in children:
        if re.search(r"(?<![\w:])" + c + r"::", text):
            paths.append(("self::" + c))
    own = list(m) if m != ("main",) else []
    for p in paths:
        parts = p.split(" as ")[0].split("::")
        if parts[0] in ("crate", "mjdrive"):
            target = parts[1:]
        elif parts[0] == "self":
            target = (own if m != ("main",) else ["main"]) + parts[1:]
            if m == ("main",):
                target = parts[1:]
        elif parts[0] == "super":
            base = own[:-1] if not f.endswith("mod.rs") else own[:-1]
            if f.endswith("mod.rs"):
                base = own[:-1]
            while parts and parts[0] == "super":
                parts = parts[1:]
            target = base + parts
        else:
            continue
        t = resolve(target)
        if t is not None and t != m and t != ():
            edges[m].add(t)

def name(m):
    return "::".join(m) or "lib"

def components(edges):
    """Tarjan's strongly connected components of `edges` (node -> set of nodes)."""
    index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]; counter[0] += 1
        stack.append(v); on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w); low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop(); on.discard(w); comp.append(w)
                if w == v:
                    break
            sccs.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return [sorted(c) for c in sccs if len(c) > 1]

sys.setrecursionlimit(10000)
top = {}
for m, ts in edges.items():
    if m in ((), ("main",)):
        continue
    top.setdefault((m[0],), set()).update((t[0],) for t in ts if t[0] != m[0])
for m in list(top):
    for t in list(top[m]):
        top.setdefault(t, set())
if "--edges" in sys.argv:
    for m in sorted(edges):
        print(f"{name(m)} -> {', '.join(sorted(name(t) for t in edges[m]))}")
found = 0
for what, g in (("files", edges), ("modules", top)):
    for c in components(g):
        found += 1
        inside = set(c)
        print(f"cycle of {len(c)} {what}: " + "; ".join(f"{name(m)} -> {', '.join(sorted(name(t) for t in g[m] if t in inside))}" for m in c))
sys.exit(1 if found else 0)
