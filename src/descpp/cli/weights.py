"""``descpp weights``: list, fetch and verify the named weights (see :mod:`descpp.hub`)."""
from __future__ import annotations

import json

from ..hub import REGISTRY, fetch, listing, verify


def register(sub):
    p = sub.add_parser("weights", help="named weights: list, fetch the authors' checkpoints, verify")
    wsub = p.add_subparsers(dest="weights_command", required=True)
    ls = wsub.add_parser("list", help="names, presets, whether cached, where")
    ls.add_argument("--json", action="store_true")
    ls.set_defaults(func=_run_list)
    f = wsub.add_parser("fetch", help="download and verify into the cache")
    f.add_argument("name", nargs="+", help=f"one of {', '.join(REGISTRY)}, or 'all'")
    f.add_argument("--base-url", default=None, help="mirror laid out like the authors' repository")
    f.add_argument("--force", action="store_true", help="download again even when cached")
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=_run_fetch)
    v = wsub.add_parser("verify", help="recompute the blob id of every cached file")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=_run_verify)


def _run_list(args) -> int:
    rows = listing()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            status = ("shipped" if r["kind"] == "shipped" else "cached") if r["cached"] else "-"
            print(f"{r['name']:20s} {r['preset'] or '-':11s} {status:8s} {r['path']}")
    return 0


def _run_fetch(args) -> int:
    names = [n for n, e in REGISTRY.items() if e.kind != "shipped"] if args.name == ["all"] else args.name
    done = {n: str(fetch(n, args.base_url, progress=not args.json, force=args.force)) for n in names}
    print(json.dumps(done, indent=2) if args.json else "\n".join(f"{n}: {p}" for n, p in done.items()))
    return 0


def _run_verify(args) -> int:
    status = verify()
    print(json.dumps(status, indent=2) if args.json else
          "\n".join(f"{n:20s} {s}" for n, s in status.items()))
    return 0 if all(s in ("ok", "missing") for s in status.values()) else 1
