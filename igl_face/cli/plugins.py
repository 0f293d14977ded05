"""``igl-face plugins``: the registered plugins by kind, as a table or JSON."""

from __future__ import annotations

import argparse
import json
import sys

from igl_face.cli.params import schema_help
from igl_face.registry import registry


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plugins", help="list the registered plugins by kind")
    p.add_argument("--json", action="store_true",
                   help="print {kind: [{name, summary, params, schema, capabilities}]}")
    p.add_argument("--kind", help="only this kind")
    p.add_argument("--brief", action="store_true", help="one line per plugin, without its parameters")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    kinds = [args.kind] if args.kind else registry.kinds()
    table = {k: [registry.describe(k, n) for n in registry.names(k)] for k in kinds}
    failures = [f for f in registry.failures() if f.kind in kinds]
    if args.json:
        print(json.dumps(
            {k: [{key: d[key] for key in ("name", "summary", "params", "schema", "capabilities")} for d in v]
             for k, v in table.items()},
            indent=2,
        ))
    else:
        rows = [(k, d["name"], d["summary"]) for k, v in table.items() for d in v]
        wk = max([len("KIND")] + [len(r[0]) for r in rows])
        wn = max([len("NAME")] + [len(r[1]) for r in rows])
        head = "SUMMARY, then each parameter=default  what it does [accepted values]"
        print(f"{'KIND':<{wk}}  {'NAME':<{wn}}  {head}")
        for k, n, s in rows:
            print(f"{k:<{wk}}  {n:<{wn}}  {s}")
            if not args.brief and registry.describe(k, n)["params"]:
                print(schema_help(k, n, indent=" " * (wk + wn + 6)))
    for f in failures:
        print(f"igl-face: warning: {f.kind} plugin '{f.name}' ({f.target}) failed to load: "
              f"{f.error}", file=sys.stderr)
    return 0
