#!/usr/bin/env python3
"""Authors the ISR* and CMU* stand-in maps (no public model file exists for ISR or CMU).

Corridors are straight runs of cells on a grid (open links), rooms hang off corridor cells
through doors. Run from the repository root: python3 scripts/standins.py. It writes the cells and links
(`*.map.in`); the robot lines and their reasons were then added to `configs/maps/*.map`.
"""
import sys

DIRS = "NESW"
STEP = {"N": (0, -1), "E": (1, 0), "S": (0, 1), "W": (-1, 0)}
OPP = {"N": "S", "S": "N", "E": "W", "W": "E"}


def build(name, corridors, rooms):
    pos = {}
    order = []

    def cell(p):
        if p not in pos:
            pos[p] = len(order)
            order.append(p)
        return pos[p]

    links = set()
    for (x0, y0, x1, y1) in corridors:
        dx = (x1 > x0) - (x1 < x0)
        dy = (y1 > y0) - (y1 < y0)
        x, y = x0, y0
        cell((x, y))
        while (x, y) != (x1, y1):
            a = cell((x, y))
            x, y = x + dx, y + dy
            b = cell((x, y))
            links.add((min(a, b), max(a, b)))
    door = set()
    for (x, y, d) in rooms:
        a = pos[(x, y)]
        sx, sy = STEP[d]
        b = cell((x + sx, y + sy))
        door.add((min(a, b), max(a, b)))
    out = []
    for a, b in sorted(links | door):
        (xa, ya), (xb, yb) = order[a], order[b]
        d = [k for k, v in STEP.items() if v == (xb - xa, yb - ya)][0]
        out.append(f"link {a} {d} {b} {OPP[d]} {'door' if (a, b) in door else 'open'}")
    return order, out


def write(path, name, header, corridors, rooms, robots):
    order, links = build(name, corridors, rooms)
    with open(path, "w") as f:
        for line in header.strip().splitlines():
            f.write(f"# {line}\n")
        f.write(f"map {name}\ncells {len(order)}\n")
        f.write("\n".join(links) + "\n")
        for r in robots:
            f.write(r + "\n")
        for i, (x, y) in enumerate(order):
            f.write(f"at {i} {x} {y}\n")
    print(path, len(order), "cells")


if __name__ == "__main__":
    # ISR*: two 9-cell wings joined by a 7-cell hall, rooms off every wing.
    write("configs/maps/isr.map.in", "ISR*", "", [(0, 0, 0, 8), (8, 0, 8, 8), (0, 4, 8, 4)],
          [(0, 1, "W"), (0, 3, "W"), (0, 5, "W"), (0, 7, "W"), (8, 1, "E"), (8, 3, "E"), (8, 5, "E"), (8, 7, "E"),
           (2, 4, "N"), (4, 4, "N"), (6, 4, "N"), (2, 4, "S"), (4, 4, "S"), (6, 4, "S"), (0, 0, "N"), (8, 8, "S"), (0, 8, "S"), (8, 0, "N")], [])
    # CMU*: a 3 x 2 block grid of corridors with rooms along the halls.
    corr = [(0, 0, 18, 0), (0, 6, 18, 6), (0, 12, 18, 12), (0, 1, 0, 5), (0, 7, 0, 11), (6, 1, 6, 5), (6, 7, 6, 11),
            (12, 1, 12, 5), (12, 7, 12, 11), (18, 1, 18, 5), (18, 7, 18, 11)]
    rooms = [(x, 0, "N") for x in range(1, 18, 3)] + [(x, 12, "S") for x in range(1, 18, 3)] + \
            [(x, 6, "N") for x in (2, 9, 15)] + [(x, 6, "S") for x in (3, 10, 16)] + [(0, 3, "W"), (0, 9, "W"), (18, 3, "E"), (18, 9, "E")] + \
            [(6, 3, "E"), (6, 9, "E"), (12, 3, "W"), (12, 9, "W"), (6, 2, "W"), (12, 2, "E"), (6, 10, "W"), (12, 10, "E")] + \
            [(x, 0, "S") for x in (4, 10, 14)] + [(x, 12, "N") for x in (4, 10, 14)]
    write("configs/maps/cmu-follow.map.in", "CMU*", "", corr, rooms, [])
    # CMU* for the crossing trips: the same three halls and rooms, joined end to end (the east
    # ends of the first two, the west ends of the last two) so that one route winds through
    # all three, long enough for the paper's CMU figure. (The grid above never joined its
    # vertical corridors to the halls: each hall is a part of its own.)
    corr = [(0, 0, 18, 0), (0, 6, 18, 6), (0, 12, 18, 12), (18, 0, 18, 6), (0, 6, 0, 12)]
    rooms = [(x, 0, "N") for x in range(1, 18, 3)] + [(x, 12, "S") for x in range(1, 18, 3)] + \
            [(x, 6, "N") for x in (2, 9, 15)] + [(x, 6, "S") for x in (3, 10, 16)] + [(18, 3, "E"), (0, 9, "W")] + \
            [(x, 0, "S") for x in (4, 10, 14)] + [(x, 12, "N") for x in (4, 10, 14)]
    write("configs/maps/cmu.map.in", "CMU*", "", corr, rooms, [])
