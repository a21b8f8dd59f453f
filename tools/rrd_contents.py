#!/usr/bin/env python3
"""Prints what Rerun .rrd files hold, as JSON: per file its stores (kind, application id,
recording id), the entity paths of its recordings' chunks, and the views of its blueprints (class,
name, space origin, contents). Reads with the Python rerun-sdk (`.venv`, rerun-sdk==0.36.3).

    .venv/bin/python tools/rrd_contents.py out/rerun/*.rrd

`tests/tests/layout.rs` uses it to check that a run's recording opens with Troupe's viewer layout
(`graph/src/layout.rs`) and that every view names entity paths the stages log."""

from __future__ import annotations

import json
import sys

from rerun.experimental import RrdReader


def column(batch, suffix: str) -> list | None:
    """The values of the column whose name ends with `suffix` (`ViewBlueprint:display_name`)."""
    for i, name in enumerate(batch.schema.names):
        if name.endswith(suffix):
            return batch.column(i).to_pylist()
    return None


def first(values: list | None):
    """The first value of a component batch (a list per row) of a one-row chunk."""
    if not values or values[0] is None:
        return None
    row = values[0]
    return row[0] if isinstance(row, list) and row else row


def read(path: str) -> dict:
    reader = RrdReader(path)
    stores = []
    entities: set[str] = set()
    views: dict[str, dict] = {}
    for kind, entries in (("recording", reader.recordings()), ("blueprint", reader.blueprints())):
        for entry in entries:
            stores.append(
                {
                    "kind": kind,
                    "application_id": entry.application_id,
                    "recording_id": entry.recording_id,
                }
            )
            for chunk in reader.stream(store=entry):
                entity = str(chunk.entity_path)
                if kind == "recording":
                    entities.add(entity)
                    continue
                # a view is `/view/<id>` (class, name, origin) and `/view/<id>/ViewContents`
                parts = entity.strip("/").split("/")
                if len(parts) < 2 or parts[0] != "view":
                    continue
                view = views.setdefault(parts[1], {})
                batch = chunk.to_record_batch()
                if len(parts) == 2:
                    view["class"] = first(column(batch, "ViewBlueprint:class_identifier"))
                    view["name"] = first(column(batch, "ViewBlueprint:display_name"))
                    view["origin"] = first(column(batch, "ViewBlueprint:space_origin"))
                elif parts[2] == "ViewContents":
                    rows = column(batch, "ViewContents:query") or [[]]
                    view["contents"] = rows[0] or []
    return {
        "path": path,
        "stores": stores,
        "entities": sorted(entities),
        "views": sorted(views.values(), key=lambda v: str(v.get("name"))),
    }


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    print(json.dumps([read(p) for p in sys.argv[1:]], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
