#!/usr/bin/env python3
"""The `crate::` arrows between the modules of each crate, and any circle among them.

    python3 scripts/module_arrows.py [--list]

A module is a file under a crate's src/ (`runner/mod.rs` is `runner`, `runner/local.rs` is
`runner::local`); an arrow A -> B means A's code (not its comments) names `crate::B` (a `use` or a path). An
arrow from a module to the module that declares it (its parent, or main.rs / lib.rs) counts:
lower modules should not reach up. Prints the circles (and with --list every arrow) and exits
1 if there is a circle, 0 otherwise.
"""

import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
PATH = re.compile(r"\bcrate::([a-z_][a-z0-9_]*(?:::[a-z_][a-z0-9_]*)*)")


def module_name(src, path):
    rel = path.relative_to(src).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "mod":
        parts.pop()
    if parts in (["main"], ["lib"]):
        return "crate"
    return "::".join(parts)


def arrows(src):
    files = sorted(src.rglob("*.rs"))
    modules = {module_name(src, f): f for f in files}
    out = {}
    for name, f in modules.items():
        text = f.read_text()
        # Tests inside a file are not part of its layering.
        text = text.split("#[cfg(test)]\nmod tests")[0]
        # Comments (doc links included) are not arrows.
        text = re.sub(r"//[^\n]*", "", text)
        targets = set()
        for m in PATH.finditer(text):
            segs = m.group(1).split("::")
            # The longest prefix that is a module; an item of the crate root is `crate`.
            target = "crate"
            for k in range(len(segs), 0, -1):
                if "::".join(segs[:k]) in modules:
                    target = "::".join(segs[:k])
                    break
            if target != name:
                targets.add(target)
        out[name] = targets
    return out


def circles(graph):
    found, state, stack = [], {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                found.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    return found


def main():
    listing = "--list" in sys.argv[1:]
    bad = 0
    for src in sorted(ROOT.glob("crates/*/src")):
        graph = arrows(src)
        crate = src.parent.name
        if listing:
            for a in sorted(graph):
                for b in sorted(graph[a]):
                    print(f"{crate}: {a} -> {b}")
        for c in circles(graph):
            print(f"{crate}: circle {' -> '.join(c)}")
            bad += 1
    print(f"module_arrows: {bad} circle(s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
