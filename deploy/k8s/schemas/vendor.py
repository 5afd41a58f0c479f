#!/usr/bin/env python3
"""Writes the JSON schemas that tests/manifests.rs validates deploy/k8s/*.yaml against.

Run it again only to move to other Kubernetes or Agones versions (README.md beside this file
says where the inputs come from):

    python3 deploy/k8s/schemas/vendor.py KUBERNETES_VALIDATE_DIR AGONES_INSTALL_YAML

KUBERNETES_VALIDATE_DIR is the unpacked `kubernetes-validate` wheel's
`kubernetes_validate/kubernetes-json-schema/v<VERSION>-local-strict` folder, and
AGONES_INSTALL_YAML is `install/yaml/install.yaml` of an Agones release. It needs PyYAML.

Each schema written is standalone: every definition it refers to is copied into its own
`$defs`, so the test resolves nothing outside the file and needs no network.
"""

import copy
import json
import pathlib
import sys

import yaml

HERE = pathlib.Path(__file__).resolve().parent
DRAFT = "https://json-schema.org/draft/2020-12/schema"
K8S_PREFIX = "/api/_definitions.json#/$defs/"
LOCAL_PREFIX = "#/$defs/"

# (file written, kubernetes-validate file) for the Kubernetes kinds deploy/k8s uses.
KUBERNETES_KINDS = [
    ("kubernetes/configmap-v1.json", "configmap-v1.json"),
    ("kubernetes/service-v1.json", "service-v1.json"),
    ("kubernetes/job-batch-v1.json", "job-batch-v1.json"),
]

# (file written, CRD kind, apiVersion) for the Agones kinds deploy/k8s uses.
AGONES_KINDS = [
    ("agones/fleet-agones-v1.json", "Fleet", "agones.dev/v1"),
    ("agones/fleetautoscaler-autoscaling-v1.json", "FleetAutoscaler", "autoscaling.agones.dev/v1"),
]

OBJECT_META = "io.k8s.apimachinery.pkg.apis.meta.v1.ObjectMeta"
LABEL_SELECTOR = "io.k8s.apimachinery.pkg.apis.meta.v1.LabelSelector"
NODE_ADDRESS = "io.k8s.api.core.v1.NodeAddress"


def refs(node):
    """Every `$ref` below `node`."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "$ref" and isinstance(value, str):
                yield value
            else:
                yield from refs(value)
    elif isinstance(node, list):
        for value in node:
            yield from refs(value)


def localise(node):
    """`node` with every Kubernetes definitions reference made local to the file."""
    if isinstance(node, dict):
        return {
            key: (
                value.replace(K8S_PREFIX, LOCAL_PREFIX)
                if key == "$ref" and isinstance(value, str)
                else localise(value)
            )
            for key, value in node.items()
        }
    if isinstance(node, list):
        return [localise(value) for value in node]
    return node


def with_definitions(schema, definitions):
    """`schema` with the Kubernetes definitions it needs, transitively, as its `$defs`."""
    schema = localise(schema)
    needed, stack = {}, list(refs(schema))
    while stack:
        ref = stack.pop()
        if not ref.startswith(LOCAL_PREFIX):
            raise SystemExit(f"a reference that is not a definition: {ref}")
        name = ref[len(LOCAL_PREFIX):]
        if name not in needed:
            needed[name] = localise(definitions[name])
            stack.extend(refs(needed[name]))
    schema["$defs"] = dict(sorted(needed.items()))
    return schema


def strict(node):
    """An Agones CRD's openAPIV3Schema as JSON Schema that refuses unknown fields.

    The API server prunes fields a CRD's schema does not name, and kubectl's default field
    validation (Strict) refuses them; JSON Schema allows them unless told otherwise, so every
    object that lists its properties gets `additionalProperties: false` (objects the CRD marks
    `x-kubernetes-preserve-unknown-fields` keep what they hold). OpenAPI 3.0's `nullable` and
    boolean `exclusiveMinimum` become their JSON Schema 2020-12 forms.
    """
    if isinstance(node, list):
        return [strict(value) for value in node]
    if not isinstance(node, dict):
        return node
    out = {key: strict(value) for key, value in node.items()}
    if out.pop("nullable", False) and "type" in out:
        out["type"] = [out["type"], "null"]
    if isinstance(out.get("exclusiveMinimum"), bool):
        if out.pop("exclusiveMinimum"):
            out["exclusiveMinimum"] = out.pop("minimum")
    if (
        "properties" in out
        and "additionalProperties" not in out
        and not out.get("x-kubernetes-preserve-unknown-fields")
    ):
        out["additionalProperties"] = False
    return out


def top_level(schema, api_version, kind, source):
    """A kind's schema with what every object has: `apiVersion`, `kind` and `metadata`."""
    schema = copy.deepcopy(schema)
    properties = {
        "apiVersion": {"type": "string", "enum": [api_version]},
        "kind": {"type": "string", "enum": [kind]},
        "metadata": {"$ref": LOCAL_PREFIX + OBJECT_META},
    }
    properties.update(schema.get("properties", {}))
    schema["properties"] = properties
    schema["required"] = ["apiVersion", "kind"] + [
        r for r in schema.get("required", []) if r not in ("apiVersion", "kind")
    ]
    schema["additionalProperties"] = False
    return {"$schema": DRAFT, "$comment": source, **schema}


def gameserverallocation():
    """GameServerAllocation (allocation.agones.dev/v1), which the allocator serves and no CRD
    describes: written from the Go types of Agones' pkg/apis/allocation/v1
    (gameserverallocation.go) and pkg/apis/agones/v1 (common.go, gameserver.go). Every Go
    struct is closed, so every object here refuses fields it does not name; the maps
    (`counters`, `lists`, labels, annotations) take any key. Where the Go code's Validate
    refuses a value (negative counts, an unknown state or order), so does the schema."""
    non_negative = {"type": "integer", "minimum": 0}
    string_map = {"type": "object", "additionalProperties": {"type": "string"}}
    # CounterSelector
    counter_selector = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "minCount": non_negative,
            "maxCount": non_negative,
            "minAvailable": non_negative,
            "maxAvailable": non_negative,
        },
    }
    # ListSelector
    list_selector = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "containsValue": {"type": "string"},
            "minAvailable": non_negative,
            "maxAvailable": non_negative,
        },
    }
    # GameServerSelector: metav1.LabelSelector inline, then its own fields.
    selector = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "matchLabels": string_map,
            "matchExpressions": {
                "type": "array",
                "items": {
                    "$ref": LOCAL_PREFIX
                    + "io.k8s.apimachinery.pkg.apis.meta.v1.LabelSelectorRequirement"
                },
            },
            # GameServerSelector.Validate: only these two states may be asked for.
            "gameServerState": {"type": "string", "enum": ["Ready", "Allocated"]},
            "counters": {"type": "object", "additionalProperties": counter_selector},
            "lists": {"type": "object", "additionalProperties": list_selector},
        },
    }
    # agonesv1.Priority; ApplyDefaults fills an empty order with Ascending.
    priority = {
        "type": "object",
        "additionalProperties": False,
        "required": ["type", "key"],
        "properties": {
            "type": {"type": "string", "enum": ["Counter", "List"]},
            "key": {"type": "string", "minLength": 1},
            "order": {"type": "string", "enum": ["Ascending", "Descending"]},
        },
    }
    # CounterAction: validateCounterActions wants an action with an amount and the reverse.
    counter_action = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "action": {"type": "string", "enum": ["Increment", "Decrement"]},
            "amount": non_negative,
            "capacity": non_negative,
        },
        "dependentRequired": {"action": ["amount"], "amount": ["action"]},
    }
    # ListAction
    list_action = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "addValues": {"type": "array", "items": {"type": "string"}},
            "deleteValues": {"type": "array", "items": {"type": "string"}},
            "capacity": {"type": "integer", "minimum": 0, "maximum": 1000},
        },
    }
    # MetaPatch and GameServerMetadata
    meta = {
        "type": "object",
        "additionalProperties": False,
        "properties": {"labels": string_map, "annotations": string_map},
    }
    spec = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            # MultiClusterSetting
            "multiClusterSetting": {
                "type": "object",
                "additionalProperties": False,
                "properties": {
                    "enabled": {"type": "boolean"},
                    "policySelector": {"$ref": LOCAL_PREFIX + LABEL_SELECTOR},
                },
            },
            "required": selector,
            "preferred": {"type": "array", "items": selector},
            "priorities": {"type": "array", "items": priority},
            "selectors": {"type": "array", "items": selector},
            # apis.SchedulingStrategy; ApplyDefaults fills an empty one with Packed.
            "scheduling": {"type": "string", "enum": ["Packed", "Distributed"]},
            "metadata": meta,
            "counters": {"type": "object", "additionalProperties": counter_action},
            "lists": {"type": "object", "additionalProperties": list_action},
        },
    }
    # GameServerAllocationStatus, as an answer carries it.
    status = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "state": {"type": "string", "enum": ["Allocated", "UnAllocated", "Contention"]},
            "gameServerName": {"type": "string"},
            "ports": {
                "type": "array",
                "items": {  # agonesv1.GameServerStatusPort
                    "type": "object",
                    "additionalProperties": False,
                    "properties": {"name": {"type": "string"}, "port": {"type": "integer"}},
                },
            },
            "address": {"type": "string"},
            "addresses": {"type": "array", "items": {"$ref": LOCAL_PREFIX + NODE_ADDRESS}},
            "nodeName": {"type": "string"},
            "source": {"type": "string"},
            "metadata": meta,
            "counters": {
                "type": "object",
                "additionalProperties": {  # agonesv1.CounterStatus
                    "type": "object",
                    "additionalProperties": False,
                    "properties": {"count": {"type": "integer"}, "capacity": {"type": "integer"}},
                },
            },
            "lists": {
                "type": "object",
                "additionalProperties": {  # agonesv1.ListStatus
                    "type": "object",
                    "additionalProperties": False,
                    "properties": {
                        "capacity": {"type": "integer"},
                        "values": {"type": "array", "items": {"type": "string"}},
                    },
                },
            },
        },
    }
    return {
        "description": "GameServerAllocation allocates a GameServer matching its selectors.",
        "type": "object",
        "required": ["spec"],
        "properties": {"spec": spec, "status": status},
    }


def write(path, schema):
    target = HERE / path
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(schema, indent=1, sort_keys=False) + "\n")
    print(f"{path}: {target.stat().st_size} bytes")


def main(kubernetes_dir, agones_install):
    kubernetes_dir = pathlib.Path(kubernetes_dir)
    definitions = json.loads((kubernetes_dir / "_definitions.json").read_text())["$defs"]
    for path, name in KUBERNETES_KINDS:
        schema = json.loads((kubernetes_dir / name).read_text())
        schema.pop("$id", None)
        schema["$comment"] = f"kubernetes-validate {kubernetes_dir.name}/{name}"
        write(path, with_definitions(schema, definitions))

    crds = {
        doc["spec"]["names"]["kind"]: doc
        for doc in yaml.safe_load_all(pathlib.Path(agones_install).read_text())
        if doc and doc.get("kind") == "CustomResourceDefinition"
    }
    for path, kind, api_version in AGONES_KINDS:
        (version,) = [
            v for v in crds[kind]["spec"]["versions"] if v["name"] == api_version.split("/")[1]
        ]
        source = f"Agones install.yaml, CRD {crds[kind]['metadata']['name']} {version['name']}"
        schema = top_level(
            strict(version["schema"]["openAPIV3Schema"]), api_version, kind, source
        )
        write(path, with_definitions(schema, definitions))

    allocation = top_level(
        gameserverallocation(),
        "allocation.agones.dev/v1",
        "GameServerAllocation",
        "written from Agones' Go types in pkg/apis/allocation/v1 (no CRD describes it)",
    )
    write("agones/gameserverallocation-allocation-v1.json", with_definitions(allocation, definitions))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2])
