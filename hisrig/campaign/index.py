"""The campaign index (``campaign.json``): the plan, and the state and file of every test.

The runner writes it as tests start and finish (atomically); the analysis reads it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hisrig.campaign.plan import CampaignPlan
from hisrig.errors import HisrigError

__all__ = ["INDEX_NAME", "CampaignError", "CampaignIndex"]

INDEX_NAME = "campaign.json"
INDEX_FORMAT = "hisrig-campaign-index"
INDEX_VERSION = 1


class CampaignError(HisrigError):
    """A campaign cannot run (e.g. the folder holds another plan's campaign)."""


@dataclass
class CampaignIndex:
    """The campaign index (``campaign.json``).

    Attributes
    ----------
    path : Path
    doc : dict
        ``format``, ``version``, ``plan`` (name, source, digest, text), ``created``,
        ``start_time`` (epoch [s]), ``simulated``, ``seed``, ``rig``, ``tests`` (one entry per test
        in plan order: ``name``, ``index``, ``kind``, ``file``, ``status`` in
        ``pending|running|complete|failed|aborted``, ``started``/``finished`` (UTC ISO),
        ``seed``, ``spec`` (:meth:`TestSpec.to_dict`), ``summary`` (session summary), ``error``).
    """

    path: Path
    doc: dict[str, Any]

    @classmethod
    def create(
        cls, out_dir: Path, plan: CampaignPlan, *, simulated: bool, seed: int, start_time: float
    ) -> CampaignIndex:
        """A fresh index for ``plan``."""
        doc = {
            "format": INDEX_FORMAT,
            "version": INDEX_VERSION,
            "plan": {"name": plan.name, "source": plan.source, "digest": plan.digest, "text": plan.text,
                     "description": plan.description},
            "created": datetime.now(UTC).isoformat(),
            "start_time": float(start_time),
            "simulated": bool(simulated),
            "seed": int(seed),
            "rig": plan.rig_name,
            "rig_overrides": list(plan.rig_overrides),
            "tests": [
                {
                    "name": t.name,
                    "index": t.index,
                    "kind": t.kind,
                    "file": None,
                    "status": "pending",
                    "started": None,
                    "finished": None,
                    "seed": int(seed) + t.index,
                    "spec": t.to_dict(),
                    "summary": None,
                    "error": None,
                }
                for t in plan.tests
            ],
        }
        return cls(out_dir / INDEX_NAME, doc)

    @classmethod
    def load(cls, out_dir: Path) -> CampaignIndex | None:
        """The index in ``out_dir``, or None when there is none."""
        path = out_dir / INDEX_NAME
        if not path.exists():
            return None
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise CampaignError(f"{path}: not a readable campaign index: {err}") from err
        if not isinstance(doc, dict) or doc.get("format") != INDEX_FORMAT:
            raise CampaignError(f"{path}: not a hisrig campaign index (format {doc.get('format')!r})")
        return cls(path, doc)

    def entry(self, name: str) -> dict[str, Any]:
        """The index entry of test ``name``."""
        for e in self.doc["tests"]:
            if e["name"] == name:
                return e  # the live entry: update() changes it in place
        raise KeyError(f"{name=} is not in the campaign index {self.path}")

    def update(self, name: str, **values: Any) -> None:
        """Change entry fields and save."""
        self.entry(name).update(values)
        self.save()

    def save(self) -> None:
        """Write atomically (temporary file, fsync, rename)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".json.tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(self.doc, fh, indent=2, default=str)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)

    @property
    def tests(self) -> list[dict[str, Any]]:
        """Entries in plan order."""
        return list(self.doc["tests"])
