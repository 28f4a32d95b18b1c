"""Printing and writing a command's results: one place for the table / ``--json`` / file conventions."""
from __future__ import annotations

import json
from pathlib import Path


def emit_results(results: dict, table: str, json_out: str | None, markdown_out: str | None,
                 plot=None, plot_out: str | None = None):
    """Print the table (or the JSON with ``--json -``) and write the requested files."""
    if json_out == "-":
        print(json.dumps(results, indent=2))
    else:
        print(table)
        if json_out:
            Path(json_out).write_text(json.dumps(results, indent=2))
    if markdown_out:
        Path(markdown_out).write_text(table + "\n")
    if plot_out:
        plot(results, plot_out)
