"""A small kustomize renderer: the subset deploy/k8s uses (resources, labels, patches), and an error for the rest.

`render(dir)` returns the resources `kubectl kustomize dir` would, in order: resources (files, or directories with
their own kustomization, recursively), `labels` pairs added to every resource's metadata.labels (not to selectors),
and strategic-merge `patches` by target kind/name. Strategic merge as Kubernetes does for these fields: maps merge
recursively, lists of maps merge by their `name` key (containers, env, ports, volumes), other lists are replaced.
An unknown kustomization field raises instead of being ignored.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

SUPPORTED = {"apiVersion", "kind", "resources", "labels", "patches"}


class KustomizeError(ValueError):
    pass


def strategic_merge(base: Any, patch: Any) -> Any:
    if isinstance(base, dict) and isinstance(patch, dict):
        out = dict(base)
        for key, value in patch.items():
            out[key] = strategic_merge(base[key], value) if key in base else copy.deepcopy(value)
        return out
    if (isinstance(base, list) and isinstance(patch, list) and patch
            and all(isinstance(x, dict) and "name" in x for x in base + patch)):
        out = [copy.deepcopy(x) for x in base]
        index = {x["name"]: i for i, x in enumerate(out)}
        for item in patch:
            if item["name"] in index:
                out[index[item["name"]]] = strategic_merge(out[index[item["name"]]], item)
            else:
                out.append(copy.deepcopy(item))
        return out
    return copy.deepcopy(patch)


def _load_all(path: Path) -> list[dict]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d is not None]


def _add_labels(resource: dict, pairs: dict[str, str]) -> None:
    resource.setdefault("metadata", {}).setdefault("labels", {}).update(pairs)


def render(directory: Path) -> list[dict]:
    directory = Path(directory)
    kfile = directory / "kustomization.yaml"
    if not kfile.is_file():
        raise KustomizeError(f"{directory}: no kustomization.yaml")
    k = yaml.safe_load(kfile.read_text())
    unknown = set(k) - SUPPORTED
    if unknown:
        raise KustomizeError(f"{kfile}: fields {sorted(unknown)} are not supported by this renderer")
    resources: list[dict] = []
    for entry in k.get("resources", []):
        path = (directory / entry).resolve()
        resources += render(path) if path.is_dir() else _load_all(path)
    for item in k.get("labels", []):
        if item.get("includeSelectors", False):
            raise KustomizeError(f"{kfile}: labels with includeSelectors are not supported by this renderer")
        for r in resources:
            _add_labels(r, item["pairs"])
    for patch in k.get("patches", []):
        body = yaml.safe_load((directory / patch["path"]).read_text())
        target = patch.get("target", {"kind": body["kind"], "name": body["metadata"]["name"]})
        hits = [i for i, r in enumerate(resources)
                if r["kind"] == target["kind"] and r["metadata"]["name"] == target["name"]]
        if not hits:
            raise KustomizeError(f"{kfile}: patch {patch['path']} matches no {target['kind']}/{target['name']}")
        for i in hits:
            resources[i] = strategic_merge(resources[i], body)
    return resources
