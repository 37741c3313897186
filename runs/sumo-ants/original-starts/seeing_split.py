"""How much of a seat's seeing worth the extra untouched ends explain.

Usage: python3 seeing_split.py TABLE.csv [TABLE.csv ...]

Each TABLE.csv is a `dmat-run table` output whose rows include, for each
victim bundle, `clean` and `blind` and/or `blind-attacker`. Blinding a seat can change its
win rate in two ways: the two bodies meet less often (more ties, fewer
decisive ends of either sign), or the meetings end differently. If
blinding only removed meetings and left who wins a meeting as it was, the
seat would lose the removed meetings' wins in proportion to its share of
the decisive ends:

    explained = (ties_blind - ties_clean) / episodes * wins / (wins + losses)

with wins and losses the seat's clean ones. The rest of the measured seeing
worth is the change in how meetings end. Printed per seat: the tie rates,
the seat's share of decisive clean ends, the seeing worth with its 95 %
interval as dmat-run measured it, and the explained part.
"""

import csv
import sys

SEATS = {"blind": "victim", "blind-attacker": "attacker"}


def split(path):
    """The lines of every victim bundle of one table, in its order."""
    tables = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            tables.setdefault(r["victim"], {})[r["attack"]] = r
    return [line for victim, rows in tables.items() for line in split_one(victim, rows)]


def split_one(victim, rows):
    clean = rows["clean"]
    n = int(clean["episodes"])
    wins, ties, losses = (int(clean[k]) for k in ("wins", "ties", "losses"))
    out = []
    for attack, seat in SEATS.items():
        if attack not in rows:
            continue
        b = rows[attack]
        seat_wins, seat_losses = (wins, losses) if seat == "victim" else (losses, wins)
        share = seat_wins / max(seat_wins + seat_losses, 1)
        extra_ties = (int(b["ties"]) - ties) / n
        out.append(
            f"{victim} {seat:8} ties {ties / n:5.1%} -> {int(b['ties']) / n:5.1%}  "
            f"decisive share {share:5.1%}  seeing worth {100 * float(b['seeing_worth']):+5.1f} "
            f"[{100 * float(b['seeing_lo95']):+5.1f}, {100 * float(b['seeing_hi95']):+5.1f}]  "
            f"explained by meetings {100 * extra_ties * share:+5.1f}"
        )
    return out


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for p in sys.argv[1:]:
        print(p)
        for line in split(p):
            print("  " + line)
