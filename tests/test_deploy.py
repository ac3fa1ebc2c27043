"""deploy/: every file parses and carries the settings the docs promise.

The fast tests read the files (YAML, Dockerfile, shell), validate cluster.yaml
against the pinned Ray's autoscaler schema and the KubeRay manifests against
KubeRay's CRDs (tests/fixtures/kuberay/), and run the scripts' argument handling,
which stops before any Ray process starts. The slow test
starts a real head and a real worker with deploy/start-*.sh on this machine,
each in its own temp dir on free ports, checks the cluster, and stops exactly
the two process groups it started (never `ray stop`, which would end every
Ray process of the user on the machine).
"""

from __future__ import annotations

import copy
import functools
import gzip
import hashlib
import json
import os
import random
import re
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import urllib.error
import urllib.request
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
GL_PACKAGES = ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libosmesa6")
SHELL_SCRIPTS = sorted(DEPLOY.glob("*.sh"))
RUNNABLE_SCRIPTS = ("start-head.sh", "start-worker.sh", "stop-node.sh", "submit.sh")
YAML_FILES = sorted(DEPLOY.rglob("*.yaml"))


def load_yaml(rel: str) -> dict:
    with open(DEPLOY / rel) as f:
        doc = yaml.safe_load(f)
    assert isinstance(doc, dict), f"{rel} is not a YAML mapping"
    return doc


def script_env(**extra: str) -> dict[str, str]:
    """The environment for running a deploy script: this venv's ray first on PATH."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.update(extra)
    return env


def run_script(name: str, *args: str, env: dict[str, str] | None = None, timeout: float = 60):
    return subprocess.run(
        [str(DEPLOY / name), *args],
        env=env or script_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# --- YAML ------------------------------------------------------------------------


def test_deploy_has_every_yaml_file():
    names = {p.relative_to(DEPLOY).as_posix() for p in YAML_FILES}
    assert {"cluster.yaml", "kuberay/raycluster.yaml", "kuberay/rayjob.yaml"} <= names


@pytest.mark.parametrize("path", YAML_FILES, ids=lambda p: p.relative_to(DEPLOY).as_posix())
def test_yaml_loads_safely(path: Path):
    with open(path) as f:
        docs = [d for d in yaml.safe_load_all(f) if d is not None]
    assert docs and all(isinstance(d, dict) for d in docs)


def test_cluster_yaml_has_the_autoscaler_keys():
    cfg = load_yaml("cluster.yaml")
    for key in (
        "cluster_name",
        "provider",
        "available_node_types",
        "head_node_type",
        "setup_commands",
        "head_start_ray_commands",
        "worker_start_ray_commands",
        "file_mounts",
    ):
        assert key in cfg, f"cluster.yaml lacks {key}"
    assert cfg["provider"]["type"] == "aws"
    assert cfg["head_node_type"] in cfg["available_node_types"]
    workers = [n for n in cfg["available_node_types"] if n != cfg["head_node_type"]]
    assert workers, "cluster.yaml has no worker node type"
    for name, node in cfg["available_node_types"].items():
        assert "InstanceType" in node["node_config"], f"{name} has no InstanceType"


def test_cluster_yaml_installs_gl_then_cpu_torch_then_the_project():
    setup = "\n".join(load_yaml("cluster.yaml")["setup_commands"])
    for pkg in GL_PACKAGES:
        assert re.search(rf"apt-get install[^\n]*\b{re.escape(pkg)}\b", setup), pkg
    torch = re.search(
        r"pip install --index-url https://download\.pytorch\.org/whl/cpu "
        r"torch==2\.13\.0",
        setup,
    )
    project = re.search(r"pip install ~/depthswarm\s*$", setup, re.M)
    assert torch and project and torch.start() < project.start(), setup


def test_cluster_yaml_starts_ray_with_token_auth_and_egl():
    cfg = load_yaml("cluster.yaml")
    assert cfg["auth_mode"] == "token"
    assert "~/depthswarm" in cfg["file_mounts"]
    for key in ("head_start_ray_commands", "worker_start_ray_commands"):
        start = "\n".join(cfg[key])
        assert "RAY_AUTH_MODE=token" in start, key
        assert "MUJOCO_GL=egl" in start, key
    head = "\n".join(cfg["head_start_ray_commands"])
    assert "start-head.sh" in head and "--autoscaling-config" in head
    assert "DASHBOARD_HOST=127.0.0.1" in head
    assert "$RAY_HEAD_IP:6379" in "\n".join(cfg["worker_start_ray_commands"])


def test_cluster_yaml_passes_rays_own_schema():
    util = pytest.importorskip("ray.autoscaler._private.util")
    cfg = load_yaml("cluster.yaml")
    util.validate_config(util.prepare_config(cfg))


def ray_schema() -> dict:
    """The autoscaler schema of the installed Ray, which must be the pinned one."""
    import ray

    assert ray.__version__ == RAY_PIN, f"tests need Ray {RAY_PIN}, found {ray.__version__}"
    return json.loads((Path(ray.__file__).parent / "autoscaler" / "ray-schema.json").read_text())


def test_cluster_yaml_validates_against_the_pinned_rays_autoscaler_schema():
    jsonschema = pytest.importorskip("jsonschema")
    schema = ray_schema()
    assert "auth_mode" in schema["properties"]  # 2.61's schema; older ones refuse the key
    cfg = load_yaml("cluster.yaml")
    jsonschema.validate(cfg, schema)
    with pytest.raises(jsonschema.ValidationError, match="auth_mod"):
        jsonschema.validate({**cfg, "auth_mod": "token"}, schema)  # the check can fail


def test_cluster_yaml_head_runs_no_rollout_actors_and_says_what_public_ips_do():
    cfg = load_yaml("cluster.yaml")
    assert cfg["available_node_types"][cfg["head_node_type"]]["resources"] == {"CPU": 0}
    text = (DEPLOY / "cluster.yaml").read_text()
    assert "Only the head has a public IP" not in text
    if cfg["provider"]["use_internal_ips"] is False:
        assert "every node, head and\n  # workers alike, over its public IP" in text


# --- one Ray version everywhere ----------------------------------------------------


def pinned_ray() -> str:
    text = (REPO / "pyproject.toml").read_text()
    pins = re.findall(r'"ray\[default\]==([0-9.]+)"', text)
    assert len(pins) == 1, f"pyproject.toml must pin ray[default]==X.Y.Z once, found {pins}"
    return pins[0]


RAY_PIN = pinned_ray()


def test_ray_is_pinned_to_one_version_everywhere():
    docker = [a for k, a in dockerfile_instructions() if k == "RUN" and "ray[default]" in a]
    assert docker and all(f'"ray[default]=={RAY_PIN}"' in a for a in docker), docker
    setup = "\n".join(load_yaml("cluster.yaml")["setup_commands"])
    assert f'pip install "ray[default]=={RAY_PIN}"' in setup
    assert setup.index("ray[default]") < setup.index("pip install ~/depthswarm")
    assert load_yaml("kuberay/raycluster.yaml")["spec"]["rayVersion"] == RAY_PIN
    assert load_yaml("kuberay/rayjob.yaml")["spec"]["rayClusterSpec"]["rayVersion"] == RAY_PIN
    unpinned = re.compile(r"pip install[^\n]*\bray(\[[a-z,]+\])?(?![=\w\[])")
    for text in (setup, *docker):
        assert not unpinned.search(text), text


@pytest.mark.parametrize("kind", ["raycluster", "rayjob"])
def test_kuberay_head_offers_no_cpus_to_actors(kind: str):
    doc = load_yaml(f"kuberay/{kind}.yaml")
    spec = doc["spec"].get("rayClusterSpec", doc["spec"])
    assert spec["headGroupSpec"]["rayStartParams"]["num-cpus"] == "0"
    for group in spec["workerGroupSpecs"]:
        assert group["rayStartParams"].get("num-cpus") != "0", group["groupName"]


def containers(pod_template: dict) -> list[dict]:
    return pod_template["template"]["spec"]["containers"]


def env_of(container: dict) -> dict[str, dict]:
    return {e["name"]: e for e in container.get("env", [])}


def groups(cluster_spec: dict) -> list[dict]:
    return [cluster_spec["headGroupSpec"], *cluster_spec["workerGroupSpecs"]]


def check_cluster_spec(spec: dict) -> None:
    head = spec["headGroupSpec"]
    assert head["serviceType"] == "ClusterIP"
    assert spec["workerGroupSpecs"], "no worker group"
    images = set()
    for group in groups(spec):
        for c in containers(group):
            env = env_of(c)
            assert env["MUJOCO_GL"]["value"] == "egl", c["name"]
            assert env["LP_NUM_THREADS"]["value"] == "1", c["name"]
            requests = c["resources"]["requests"]
            assert "cpu" in requests and "memory" in requests, c["name"]
            assert c["securityContext"]["allowPrivilegeEscalation"] is False
            images.add(c["image"])
        assert group["template"]["spec"]["securityContext"]["runAsNonRoot"] is True
    assert len(images) == 1, f"head and workers run different images: {images}"


@pytest.mark.parametrize("rel", ["kuberay/raycluster.yaml", "kuberay/rayjob.yaml"])
def test_kuberay_exposes_nothing_outside_the_cluster(rel: str):
    text = (DEPLOY / rel).read_text()
    assert "NodePort" not in text and "LoadBalancer" not in text
    assert re.search(r"enableIngress:\s*true", text) is None


def test_raycluster_manifest():
    doc = load_yaml("kuberay/raycluster.yaml")
    assert doc["apiVersion"] == "ray.io/v1"
    assert doc["kind"] == "RayCluster"
    check_cluster_spec(doc["spec"])
    # The operator injects the Secret's token into every Ray container, the autoscaler
    # sidecar and its own calls; a token set only as container env would bypass it.
    assert doc["spec"]["authOptions"] == {"mode": "token", "secretName": "depthswarm-ray-auth"}
    for group in groups(doc["spec"]):
        for c in containers(group):
            assert not {"RAY_AUTH_MODE", "RAY_AUTH_TOKEN"} & set(env_of(c)), c["name"]


def test_rayjob_manifest():
    doc = load_yaml("kuberay/rayjob.yaml")
    assert doc["apiVersion"] == "ray.io/v1"
    assert doc["kind"] == "RayJob"
    spec = doc["spec"]
    entry = shlex.split(spec["entrypoint"])
    assert entry[:3] == ["python", "-m", "learner.main"]
    assert entry[entry.index("--address") + 1] == "auto"
    assert int(entry[entry.index("--actors") + 1]) >= 1
    assert yaml.safe_load(spec["runtimeEnvYAML"])["env_vars"]["MUJOCO_GL"] == "egl"
    cluster = spec["rayClusterSpec"]
    # The operator makes the token Secret and polls the job with it.
    assert cluster["authOptions"]["mode"] == "token"
    check_cluster_spec(cluster)


# --- the KubeRay manifests against KubeRay's own CRDs ---------------------------------
#
# No Kubernetes here, so the API server's check of a custom resource is done by hand: the
# `v1` schema of KubeRay's CRD (the files the operator installs, kept gzipped and byte for
# byte in tests/fixtures/kuberay/) turned into JSON Schema and run with jsonschema, as
# strictly as `kubectl apply --validate=strict`: an unknown field anywhere is an error.

KUBERAY_FIXTURES = REPO / "tests" / "fixtures" / "kuberay"
# The KubeRay releases checked: the oldest deploy/README.md allows (>= 1.6; 1.6's latest
# patch) and the newest. Each: the tag's commit and the git blob id of each CRD file
# (ray-operator/config/crd/bases/...); tests/fixtures/kuberay/regenerate.sh prints both.
KUBERAY_CRDS = {
    "v1.6.2": ("598eb66aa077c55ae04fa87b192238a3ec184e88", {
        "ray.io_rayclusters.yaml": "2f432d40d9cc90132d6107264260e966f503ceb7",
        "ray.io_rayjobs.yaml": "3faf478c0ac3cec0d2cea389ac9182c5adb9c464",
    }),
    "v1.7.0": ("59d663aeec13760646da3db9c1cf8cfe883e30b7", {
        "ray.io_rayclusters.yaml": "ff0be58ada3bd457605eff1f258c16df21e61e21",
        "ray.io_rayjobs.yaml": "c7d3f081af8cf08c256a8c33a0c3b6ea28b816a0",
    }),
}
KUBERAY_MANIFESTS = {  # kind: (the manifest under deploy/, its CRD file)
    "RayCluster": ("kuberay/raycluster.yaml", "ray.io_rayclusters.yaml"),
    "RayJob": ("kuberay/rayjob.yaml", "ray.io_rayjobs.yaml"),
}
INT_FORMATS = {"int32": (-(2**31), 2**31 - 1), "int64": (-(2**63), 2**63 - 1)}
# The keywords a structural OpenAPI v3 schema (apiextensions.k8s.io/v1) may use. Any other
# is an error, so a newer CRD cannot slip a rule past this check unread.
PLAIN_KEYWORDS = {"type", "required", "enum", "default", "pattern", "format", "minimum", "maximum",
                  "minLength", "maxLength", "minItems", "maxItems", "minProperties",
                  "maxProperties", "multipleOf", "uniqueItems"}
IGNORED_KEYWORDS = {"description", "example", "title", "externalDocs",
                    "x-kubernetes-map-type"}
K8S_KEYWORDS = {"x-kubernetes-preserve-unknown-fields", "x-kubernetes-int-or-string",
                "x-kubernetes-embedded-resource", "x-kubernetes-list-type",
                "x-kubernetes-list-map-keys", "x-kubernetes-validations"}
SCHEMA_KEYWORDS = {"properties", "items", "additionalProperties", "anyOf", "allOf", "oneOf",
                   "not", "nullable", "exclusiveMinimum", "exclusiveMaximum"}
# metav1.ObjectMeta, which the API server checks for every object (a CRD's schema says
# only `metadata: {type: object}`).
OBJECT_META = {
    "type": "object",
    "additionalProperties": False,
    "anyOf": [{"required": ["name"]}, {"required": ["generateName"]}],
    "properties": {
        **{k: {"type": "string"} for k in (
            "name", "generateName", "namespace", "selfLink", "uid", "resourceVersion",
            "creationTimestamp", "deletionTimestamp")},
        "generation": {"type": "integer", "format": "int64"},
        "deletionGracePeriodSeconds": {"type": "integer", "format": "int64"},
        "labels": {"type": "object", "additionalProperties": {"type": "string"}},
        "annotations": {"type": "object", "additionalProperties": {"type": "string"}},
        "finalizers": {"type": "array", "items": {"type": "string"}},
        "ownerReferences": {"type": "array", "items": {
            "type": "object", "required": ["apiVersion", "kind", "name", "uid"],
            "additionalProperties": False,
            "properties": {**{k: {"type": "string"} for k in ("apiVersion", "kind", "name",
                                                               "uid")},
                           "controller": {"type": "boolean"},
                           "blockOwnerDeletion": {"type": "boolean"}}}},
        "managedFields": {"type": "array", "items": {"type": "object"}},
    },
}


class StrictLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping: kubectl's strict
    validation reports a duplicate field, where yaml.safe_load keeps the last silently."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, str) and key in seen:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"found duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


def load_manifest(rel: str) -> dict:
    with open(DEPLOY / rel) as f:
        docs = [d for d in yaml.load_all(f, Loader=StrictLoader) if d is not None]
    assert len(docs) == 1 and isinstance(docs[0], dict), f"{rel}: one YAML mapping expected"
    return docs[0]


def git_blob_id(data: bytes) -> str:
    """What `git hash-object` prints for a file holding ``data``."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


@functools.cache
def crd_document(release: str, name: str) -> dict:
    data = gzip.decompress((KUBERAY_FIXTURES / release / f"{name}.gz").read_bytes())
    return yaml.load(data, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def crd_json_schema(node: dict) -> dict:
    """One node of a CRD's structural OpenAPI v3 schema as JSON Schema (2020-12), as strict
    as the API server with `--validate=strict`:

    * an object without ``additionalProperties`` or ``x-kubernetes-preserve-unknown-fields``
      takes only the fields its ``properties`` lists (the API server would prune any other:
      an unknown field); one with ``x-kubernetes-preserve-unknown-fields`` takes any field,
      and still checks the ones it lists;
    * ``x-kubernetes-int-or-string``: an integer or a string (KubeRay's CRDs also spell it
      as ``anyOf``; a ``pattern`` beside it, the resource-quantity one, applies to strings);
    * ``x-kubernetes-embedded-resource``: ``apiVersion``, ``kind`` and ``metadata`` allowed,
      ``apiVersion`` and ``kind`` required;
    * ``nullable: true`` also takes null; elsewhere null is refused (the API server would
      drop it: in a manifest it is a mistake);
    * ``format`` int32 / int64: the integer's range (``crd_format_checker``); other formats
      as jsonschema's checker for them, none if it has none (the API server ignores unknown
      formats);
    * ``x-kubernetes-list-type`` set / map: items, or their map keys, unique;
    * ``x-kubernetes-validations`` (CEL) is not evaluated here: a rule other than a
      transition rule (``oldSelf``, checked on update only) is an error wherever a manifest
      sets the field, so no manifest passes a rule unchecked.
    """
    unknown = set(node) - PLAIN_KEYWORDS - IGNORED_KEYWORDS - K8S_KEYWORDS - SCHEMA_KEYWORDS
    if unknown:
        raise ValueError(f"CRD schema keyword(s) this check does not handle: {sorted(unknown)}")
    out = {k: v for k, v in node.items() if k in PLAIN_KEYWORDS}
    if "properties" in node:
        out["properties"] = {k: crd_json_schema(v) for k, v in node["properties"].items()}
    for kw in ("items", "not"):
        if kw in node:
            out[kw] = crd_json_schema(node[kw])
    for kw in ("anyOf", "allOf", "oneOf"):
        if kw in node:
            out[kw] = [crd_json_schema(s) for s in node[kw]]
    extra = node.get("additionalProperties")
    if extra is not None:
        out["additionalProperties"] = crd_json_schema(extra) if isinstance(extra, dict) else extra
    for kw, bound in (("exclusiveMinimum", "minimum"), ("exclusiveMaximum", "maximum")):
        if node.get(kw) is True:  # OpenAPI 3.0's boolean form
            if bound in out:
                out[kw] = out.pop(bound)
        elif kw in node and node[kw] is not False:
            out[kw] = node[kw]
    for kw in ("x-kubernetes-list-type", "x-kubernetes-list-map-keys",
               "x-kubernetes-validations"):
        if kw in node:
            out[kw] = node[kw]  # checked by crd_validator's own keywords
    if node.get("x-kubernetes-int-or-string") and "type" not in node and "anyOf" not in node:
        out["anyOf"] = [{"type": "integer"}, {"type": "string"}]
    if node.get("x-kubernetes-embedded-resource"):
        props = out.setdefault("properties", {})
        props.setdefault("apiVersion", {"type": "string"})
        props.setdefault("kind", {"type": "string"})
        props.setdefault("metadata", OBJECT_META)
        out["required"] = sorted({*out.get("required", ()), "apiVersion", "kind"})
    is_object = out.get("type") == "object" or "properties" in out
    if (is_object and "additionalProperties" not in out
            and node.get("x-kubernetes-preserve-unknown-fields") is not True):
        out["additionalProperties"] = False
    if node.get("nullable") is True:
        out = {"anyOf": [{"type": "null"}, out]}
    return out


def _check_list_type(validator, list_type, instance, schema):
    if not validator.is_type(instance, "array"):
        return
    if list_type == "set":
        keys = [json.dumps(item, sort_keys=True) for item in instance]
    elif list_type == "map":
        names = schema.get("x-kubernetes-list-map-keys", [])
        fields = schema.get("items", {}).get("properties", {})
        keys = [json.dumps([item.get(k, fields.get(k, {}).get("default")) for k in names])
                if isinstance(item, dict) else None for item in instance]
    else:  # atomic
        return
    for i, key in enumerate(keys):
        if key is not None and key in keys[:i]:
            first = keys.index(key)
            yield jsonschema_module().ValidationError(
                f"item {i} repeats item {first}'s "
                f"{'value' if list_type == 'set' else 'keys ' + key} "
                f"(x-kubernetes-list-type: {list_type})")


def _check_cel(validator, rules, instance, schema):
    for rule in rules:
        if "oldSelf" not in rule["rule"]:
            yield jsonschema_module().ValidationError(
                f"CEL rule not evaluated by this test: {rule['rule']!r} "
                f"({rule.get('message', '')}); check it, then teach crd_validator to")


def jsonschema_module():
    return pytest.importorskip("jsonschema")


@functools.cache
def crd_format_checker():
    js = jsonschema_module()
    checker = js.FormatChecker()
    for fmt, (lo, hi) in INT_FORMATS.items():
        checker.checks(fmt)(lambda v, lo=lo, hi=hi: not isinstance(v, int) or lo <= v <= hi)
    return checker


@functools.cache
def crd_validator_class():
    js = jsonschema_module()
    return js.validators.extend(js.Draft202012Validator, {
        "x-kubernetes-list-type": _check_list_type,
        "x-kubernetes-validations": _check_cel,
    })


def schema_validator(schema: dict):
    return crd_validator_class()(schema, format_checker=crd_format_checker())


@functools.cache
def crd_validator(release: str, kind: str):
    """The validator of a whole ``kind`` object (apiVersion, kind, metadata, spec) by the
    ``v1`` schema of that KubeRay release's CRD."""
    crd = crd_document(release, KUBERAY_MANIFESTS[kind][1])
    assert crd["kind"] == "CustomResourceDefinition" and crd["spec"]["names"]["kind"] == kind
    (v1,) = [v for v in crd["spec"]["versions"] if v["name"] == "v1"]
    assert v1["served"] and v1["storage"], f"{release} {kind}: v1 not the served storage version"
    schema = crd_json_schema(v1["schema"]["openAPIV3Schema"])
    schema["properties"].update(apiVersion={"const": f"{crd['spec']['group']}/v1"},
                                kind={"const": kind}, metadata=OBJECT_META)
    schema["required"] = sorted({*schema.get("required", ()), "apiVersion", "kind", "metadata"})
    crd_validator_class().check_schema(schema)
    return schema_validator(schema)


def json_path(parts) -> str:
    """``$.spec.workerGroupSpecs[0].rayStartParams['num-cpus']``: a JSONPath of keys and
    indexes (jsonschema's own ``json_path`` spells it so from 4.2x, older ones differ)."""
    out = "$"
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        elif re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", p):
            out += f".{p}"
        else:
            out += "['" + p.replace("\\", "\\\\").replace("'", "\\'") + "']"
    return out


def schema_errors(validator, doc: dict) -> list[str]:
    """Every error, as "JSON path: message"; an unknown field as "$.path.field: unknown
    field" (what `kubectl apply --validate=strict` would name)."""
    out = []
    for e in validator.iter_errors(doc):
        where = [*e.absolute_path]
        if e.validator == "additionalProperties" and e.validator_value is False:
            known = e.schema.get("properties", {})
            out += [f"{json_path([*where, k])}: unknown field" for k in e.instance
                    if k not in known]
        else:
            out.append(f"{json_path(where)}: {e.message}")
    return sorted(out)


def crd_errors(doc: dict, release: str, kind: str) -> list[str]:
    return schema_errors(crd_validator(release, kind), doc)


def test_kuberay_crd_fixtures_are_the_released_files():
    readme = (KUBERAY_FIXTURES / "README.md").read_text()
    assert "Apache License" in readme and "regenerate.sh" in readme
    deploy_readme = (DEPLOY / "README.md").read_text()
    for release, (commit, blobs) in KUBERAY_CRDS.items():
        assert release in readme and commit in readme, release
        assert f"KubeRay {release}" in deploy_readme, f"deploy/README.md does not name {release}"
        for name, blob in blobs.items():
            data = gzip.decompress((KUBERAY_FIXTURES / release / f"{name}.gz").read_bytes())
            assert git_blob_id(data) == blob, f"{release}/{name} is not KubeRay's file"
            assert blob in readme, f"README.md does not list {release}/{name}'s blob {blob}"
    stored = sorted(p.relative_to(KUBERAY_FIXTURES).as_posix()
                    for p in KUBERAY_FIXTURES.rglob("*.gz"))
    assert stored == sorted(f"{r}/{n}.gz" for r, (_, b) in KUBERAY_CRDS.items() for n in b)
    assert sum((KUBERAY_FIXTURES / p).stat().st_size for p in stored) < 1_000_000


@pytest.mark.parametrize("release", KUBERAY_CRDS)
@pytest.mark.parametrize("kind", KUBERAY_MANIFESTS)
def test_kuberay_manifest_passes_its_crd_strictly(kind: str, release: str):
    rel = KUBERAY_MANIFESTS[kind][0]
    doc = load_manifest(rel)
    assert "status" not in doc, f"{rel} sets status, which the operator owns"
    assert crd_errors(doc, release, kind) == [], f"{rel} against KubeRay {release}'s CRD"


DELETE = object()
HEAD_CONTAINER = ("headGroupSpec", "template", "spec", "containers", 0)
# (kind, changes as (path under the object, new value or DELETE), the JSON path every
# error must name, words one of them must hold)
KUBERAY_MISTAKES = {
    "misspelled-field": ("RayCluster", [(("spec", "rayVersion"), DELETE),
                                        (("spec", "rayVersoin"), "2.61.0")],
                         "$.spec.rayVersoin", "unknown field"),
    "replicas-as-list": ("RayCluster", [(("spec", "workerGroupSpecs", 0, "replicas"), [2])],
                         "$.spec.workerGroupSpecs[0].replicas", "is not of type 'integer'"),
    "replicas-past-int32": ("RayCluster",
                            [(("spec", "workerGroupSpecs", 0, "replicas"), 2**31)],
                            "$.spec.workerGroupSpecs[0].replicas", "int32"),
    "misspelled-deep-field": ("RayJob", [(("spec", "rayClusterSpec", *HEAD_CONTAINER,
                                           "imagePullPolcy"), "Always")],
                              "$.spec.rayClusterSpec.headGroupSpec.template.spec.containers[0]"
                              ".imagePullPolcy", "unknown field"),
    "rayjob-replicas-as-list": ("RayJob", [(("spec", "rayClusterSpec", "workerGroupSpecs", 0,
                                             "replicas"), [2])],
                                "$.spec.rayClusterSpec.workerGroupSpecs[0].replicas",
                                "is not of type 'integer'"),
    "cpu-not-a-quantity": ("RayCluster", [(("spec", *HEAD_CONTAINER, "resources", "limits",
                                            "cpu"), "four")],
                           "$.spec.headGroupSpec.template.spec.containers[0].resources.limits"
                           ".cpu", "does not match"),
    "cpu-as-list": ("RayCluster", [(("spec", *HEAD_CONTAINER, "resources", "limits", "cpu"),
                                    [4])],
                    "$.spec.headGroupSpec.template.spec.containers[0].resources.limits.cpu",
                    "is not valid under any of the given schemas"),
    "start-param-not-a-string": ("RayCluster", [(("spec", "headGroupSpec", "rayStartParams",
                                                  "num-cpus"), 0)],
                                 "$.spec.headGroupSpec.rayStartParams['num-cpus']",
                                 "is not of type 'string'"),
    "auth-mode-not-in-enum": ("RayJob", [(("spec", "rayClusterSpec", "authOptions", "mode"),
                                          "tokens")],
                              "$.spec.rayClusterSpec.authOptions.mode", "is not one of"),
    "container-without-name": ("RayCluster", [(("spec", *HEAD_CONTAINER, "name"), DELETE)],
                               "$.spec.headGroupSpec.template.spec.containers[0]",
                               "'name' is a required property"),
    "env-name-twice": ("RayCluster", [(("spec", *HEAD_CONTAINER, "env", 3),
                                       {"name": "MUJOCO_GL", "value": "osmesa"})],
                       "$.spec.headGroupSpec.template.spec.containers[0].env",
                       '["MUJOCO_GL"]'),
    "null-field": ("RayCluster", [(("spec", "rayVersion"), None)], "$.spec.rayVersion",
                   "None is not of type 'string'"),
    "old-api-version": ("RayJob", [(("apiVersion",), "ray.io/v1alpha1")], "$.apiVersion",
                        "'ray.io/v1' was expected"),
    "misspelled-metadata": ("RayJob", [(("metadata", "lables"), {"a": "b"})],
                            "$.metadata.lables", "unknown field"),
    "cel-guarded-field": ("RayCluster", [(("spec", "managedBy"), "ray.io/kuberay-operator")],
                          "$.spec.managedBy", "CEL rule not evaluated"),
}


def with_changes(doc: dict, changes) -> dict:
    doc = copy.deepcopy(doc)
    for path, value in changes:
        node = doc
        for key in path[:-1]:
            node = node[key]
        if value is DELETE:
            del node[path[-1]]
        elif isinstance(node, list) and path[-1] == len(node):
            node.append(value)
        else:
            node[path[-1]] = value
    return doc


@pytest.mark.parametrize("release", KUBERAY_CRDS)
@pytest.mark.parametrize("mistake", KUBERAY_MISTAKES)
def test_kuberay_crd_check_names_the_path_of_each_mistake(mistake: str, release: str):
    kind, changes, path, words = KUBERAY_MISTAKES[mistake]
    doc = with_changes(load_manifest(KUBERAY_MANIFESTS[kind][0]), changes)
    errors = crd_errors(doc, release, kind)
    assert errors, f"{mistake}: no error"
    assert all(e.startswith(path + ":") for e in errors), errors
    assert any(words in e for e in errors), errors


@pytest.mark.parametrize("release", KUBERAY_CRDS)
@pytest.mark.parametrize("cpu", [4, "4", "500m", "1.5"])
def test_kuberay_crd_check_takes_int_or_string_quantities(cpu, release: str):
    doc = load_manifest("kuberay/raycluster.yaml")
    doc = with_changes(doc, [(("spec", *HEAD_CONTAINER, "resources", "limits", "cpu"), cpu)])
    assert crd_errors(doc, release, "RayCluster") == []


def test_crd_schema_conversion_handles_the_openapi_extensions():
    """The extensions KubeRay's CRDs use (int-or-string, list types, formats), and those a
    newer CRD may bring (preserve-unknown-fields, embedded resources, nullable)."""
    item = {"type": "object", "required": ["port"],
            "properties": {"port": {"type": "integer"},
                           "protocol": {"type": "string", "default": "TCP"}}}
    validator = schema_validator(crd_json_schema({"type": "object", "properties": {
        "open": {"type": "object", "x-kubernetes-preserve-unknown-fields": True,
                 "properties": {"a": {"type": "string"}}},
        "anything": {"x-kubernetes-preserve-unknown-fields": True},
        "closed": {"type": "object", "properties": {"a": {"type": "string"}}},
        "empty": {"type": "object"},
        "map": {"type": "object", "additionalProperties": {"type": "string"}},
        "port": {"x-kubernetes-int-or-string": True},
        "n": {"type": "integer", "format": "int32"},
        "big": {"type": "integer", "format": "int64"},
        "maybe": {"type": "string", "nullable": True},
        "tags": {"type": "array", "items": {"type": "string"}, "x-kubernetes-list-type": "set"},
        "ports": {"type": "array", "items": item, "x-kubernetes-list-type": "map",
                  "x-kubernetes-list-map-keys": ["port", "protocol"]},
        "pod": {"type": "object", "x-kubernetes-embedded-resource": True,
                "x-kubernetes-preserve-unknown-fields": True},
    }}))
    good = {"open": {"a": "x", "b": {"c": [1]}}, "anything": [1, {"x": None}], "closed": {"a": "x"},
            "empty": {}, "map": {"k": "v"}, "port": 8080, "n": 2**31 - 1, "big": 2**40,
            "maybe": None, "tags": ["a", "b"],
            "ports": [{"port": 1}, {"port": 1, "protocol": "UDP"}],
            "pod": {"apiVersion": "v1", "kind": "Pod", "metadata": {"name": "p"}, "spec": {}}}
    assert schema_errors(validator, good) == []
    assert schema_errors(validator, {**good, "port": "http"}) == []
    bad = {
        "open": ({"a": 1}, "$.open.a: 1 is not of type 'string'"),
        "closed": ({"a": "x", "b": 1}, "$.closed.b: unknown field"),
        "empty": ({"x": 1}, "$.empty.x: unknown field"),
        "map": ({"k": 1}, "$.map.k: 1 is not of type 'string'"),
        "port": (1.5, "$.port: 1.5 is not valid under any of the given schemas"),
        "n": (2**31, "$.n: 2147483648 is not a 'int32'"),
        "tags": (["a", "a"], "$.tags: item 1 repeats item 0's value"),
        "ports": ([{"port": 1}, {"port": 1, "protocol": "TCP"}],
                  "$.ports: item 1 repeats item 0's keys [1, \"TCP\"]"),
        "pod": ({"spec": {}}, "$.pod: 'apiVersion' is a required property"),
    }
    for field, (value, message) in bad.items():
        errors = schema_errors(validator, {**good, field: value})
        assert any(e.startswith(message) for e in errors), (field, errors)
    assert schema_errors(validator, {**good, "extra": 1}) == ["$.extra: unknown field"]
    with pytest.raises(ValueError, match="x-kubernetes-new-rule"):
        crd_json_schema({"type": "object", "x-kubernetes-new-rule": True})


def test_strict_yaml_loader_refuses_a_duplicate_key():
    text = "spec:\n  rayVersion: '2.61.0'\n  rayVersion: '2.60.0'\n"
    assert yaml.safe_load(text) == {"spec": {"rayVersion": "2.60.0"}}  # silently the last
    with pytest.raises(yaml.constructor.ConstructorError, match="duplicate key 'rayVersion'"):
        yaml.load(text, Loader=StrictLoader)


# --- Dockerfile ------------------------------------------------------------------


def dockerfile_instructions() -> list[tuple[str, str]]:
    text = (DEPLOY / "Dockerfile").read_text()
    lines = [ln for ln in text.splitlines() if not ln.lstrip().startswith("#")]
    joined = re.sub(r"\\\n", " ", "\n".join(lines))
    out = []
    for ln in joined.splitlines():
        if ln.strip():
            word, _, rest = ln.strip().partition(" ")
            out.append((word.upper(), " ".join(rest.split())))
    return out


def test_dockerfile_base_gl_torch_env_and_user():
    ins = dockerfile_instructions()
    kinds = [k for k, _ in ins]
    assert ins[0][0] == "FROM" and ins[0][1].startswith("python:3.11"), ins[0]
    apt = next(arg for k, arg in ins if k == "RUN" and "apt-get install" in arg)
    for pkg in (*GL_PACKAGES, "libglvnd0"):
        assert re.search(rf"\b{re.escape(pkg)}\b", apt), pkg
    runs = [arg for k, arg in ins if k == "RUN"]
    torch = next(i for i, a in enumerate(runs) if "torch==2.13.0" in a)
    assert "--index-url https://download.pytorch.org/whl/cpu" in runs[torch]
    project = next(i for i, a in enumerate(runs) if re.search(r"pip install /opt/depthswarm", a))
    assert torch < project
    env = " ".join(arg for k, arg in ins if k == "ENV")
    assert "MUJOCO_GL=egl" in env and "LP_NUM_THREADS=1" in env
    users = [arg for k, arg in ins if k == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert kinds.index("USER") > max(i for i, k in enumerate(kinds) if k == "RUN")


def test_dockerignore_keeps_secrets_and_venv_out_and_buildkit_finds_it():
    ignore = (DEPLOY / ".dockerignore").read_text().split()
    for pattern in (".git", ".venv", "**/auth_token"):
        assert pattern in ignore, pattern
    # BuildKit reads <Dockerfile>.dockerignore beside a Dockerfile given with -f.
    per_file = DEPLOY / "Dockerfile.dockerignore"
    assert per_file.read_text() == (DEPLOY / ".dockerignore").read_text()


# --- shell scripts ---------------------------------------------------------------


def test_deploy_has_the_scripts():
    assert {p.name for p in SHELL_SCRIPTS} >= {*RUNNABLE_SCRIPTS, "node-common.sh"}


@pytest.mark.parametrize("path", SHELL_SCRIPTS, ids=lambda p: p.name)
def test_shell_script_parses_and_is_strict(path: Path):
    res = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    if path.name in RUNNABLE_SCRIPTS:
        assert os.access(path, os.X_OK), f"{path.name} is not executable"
        assert "set -euo pipefail" in path.read_text()


def test_shellcheck_is_clean():
    shellcheck = shutil.which("shellcheck")
    if shellcheck is None:
        pytest.skip("shellcheck not installed (apt-get install shellcheck)")
    res = subprocess.run(
        [shellcheck, "-x", "-P", str(DEPLOY), *map(str, SHELL_SCRIPTS)],
        capture_output=True,
        text=True,
        cwd=DEPLOY,
    )
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.parametrize(
    ("name", "words"),
    [
        (
            "start-head.sh",
            (
                "DASHBOARD_HOST=127.0.0.1",
                "RAY_AUTH_MODE=token",
                "GCS_PORT",
                "MUJOCO_GL=egl",
                "--temp-dir",
                "--num-cpus",
            ),
        ),
        ("start-worker.sh", ("HEAD_ADDRESS", "RAY_AUTH_TOKEN_PATH", "MIN_WORKER_PORT")),
        ("stop-node.sh", ("TEMP_DIR", "SIGKILL")),
        ("submit.sh", ("http://127.0.0.1:8265", "ACTORS", "RAY_AUTH_TOKEN")),
    ],
)
def test_help_exits_zero_and_documents_settings(name: str, words: tuple[str, ...]):
    res = run_script(name, "--help")
    assert res.returncode == 0, res.stderr
    for word in words:
        assert word in res.stdout, f"{name} --help does not mention {word}"


def no_ray_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """Settings for a script run that must stop before `ray start`: should it not,
    RAY_BIN=false fails that start (exit 1, not 2) instead of starting Ray."""
    return script_env(RAY_BIN="false", HOME=str(tmp_path), **extra)


def test_start_worker_refuses_without_head_address(tmp_path: Path):
    res = run_script("start-worker.sh", env=no_ray_env(tmp_path, HEAD_ADDRESS=""))
    assert res.returncode == 2
    assert "HEAD_ADDRESS" in res.stderr


@pytest.mark.parametrize(
    "extra",
    [
        {"GCS_PORT": "70000"},
        {"MIN_WORKER_PORT": "12000", "MAX_WORKER_PORT": "11000"},
        {"RAY_AUTH_MODE": "off"},
        {"NUM_CPUS": "two"},
    ],
    ids=["port-range", "worker-ports", "auth-mode", "num-cpus"],
)
def test_start_head_rejects_bad_settings_before_starting_ray(tmp_path: Path, extra: dict[str, str]):
    res = run_script("start-head.sh", env=no_ray_env(tmp_path, **extra))
    assert res.returncode == 2, res.stdout + res.stderr
    assert "error:" in res.stderr and next(iter(extra.values())) in res.stderr


@pytest.mark.parametrize("version,refused", [("2.40.0", True), ("2.51.9", True),
                                              ("2.52.0", False), ("2.61.0", False)])
def test_token_auth_needs_a_ray_that_has_it(tmp_path: Path, version: str, refused: bool):
    """An older Ray ignores RAY_AUTH_MODE=token: the scripts refuse to start it unprotected."""
    import tempfile

    fake = tmp_path / "ray"
    short_tmp = tempfile.mkdtemp(prefix="dsv", dir="/tmp")  # Ray's socket-path limit
    # --version reports `version`; `ray start` fails with 1, so a start attempt is visible
    fake.write_text("#!/bin/bash\nif [[ $1 == --version ]]; then\n"
                    f'  echo "ray, version {version}"\n  exit 0\nfi\nexit 1\n')
    fake.chmod(0o755)
    res = run_script("start-head.sh", env=script_env(
        RAY_BIN=str(fake), HOME=str(tmp_path), RAY_AUTH_TOKEN="a" * 32,
        TEMP_DIR=short_tmp))
    if refused:
        assert res.returncode == 2, res.stdout + res.stderr
        assert version in res.stderr and "2.52" in res.stderr
    else:  # the version passes; the (fake) `ray start` itself fails
        assert res.returncode == 1, res.stdout + res.stderr
        assert "token authentication" not in res.stderr


def test_start_worker_refuses_without_the_heads_token(tmp_path: Path):
    env = no_ray_env(
        tmp_path,
        HEAD_ADDRESS="127.0.0.1:6379",
        RAY_AUTH_TOKEN="",
        RAY_AUTH_TOKEN_PATH=str(tmp_path / "missing"),
    )
    res = run_script("start-worker.sh", env=env)
    assert res.returncode == 2
    assert "token" in res.stderr and not (tmp_path / "missing").exists()


def submit_dry_run(**extra: str) -> list[str]:
    res = run_script(
        "submit.sh", "--dry-run", "--", "--total-steps", "100", env=script_env(**extra)
    )
    assert res.returncode == 0, res.stderr
    line = res.stdout.strip()
    assert line.startswith("RAY_AUTH_MODE=token "), line
    return shlex.split(line)[1:]


def test_submit_builds_the_job_submit_command():
    argv = submit_dry_run(ACTORS="3")
    assert argv[1:3] == ["job", "submit"]
    assert argv[argv.index("--address") + 1] == "http://127.0.0.1:8265"
    assert Path(argv[argv.index("--working-dir") + 1]) == REPO
    runtime_env = json.loads(argv[argv.index("--runtime-env-json") + 1])
    assert runtime_env["env_vars"]["MUJOCO_GL"] == "egl"
    assert ".venv" in runtime_env["excludes"]
    entry = argv[argv.index("--") + 1 :]
    assert entry == [
        "python",
        "-m",
        "learner.main",
        "--address",
        "auto",
        "--actors",
        "3",
        "--total-steps",
        "100",
    ]


def test_submit_uploads_the_shipped_policies_but_no_run_output(tmp_path: Path):
    """The excludes as Ray's own working_dir packaging applies them."""
    from ray._private.runtime_env.packaging import _dir_travel, _get_excludes

    argv = submit_dry_run()
    excludes = json.loads(argv[argv.index("--runtime-env-json") + 1])["excludes"]
    tree = ["learner/main.py", "policies/default.pt", "policies/generalist_v6.pt",
            "runs/r1/checkpoints/ckpt_000010.pt", "runs/r1/metrics.jsonl",
            "experiments/x/checkpoints/best.pt", ".venv/bin/python", ".git/HEAD",
            "envsim/__pycache__/m.pyc"]
    for rel in tree:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"x")
    sent: list[str] = []
    _dir_travel(tmp_path, [_get_excludes(tmp_path, excludes)],
                lambda p: sent.append(p.relative_to(tmp_path).as_posix()) if p.is_file() else None,
                include_gitignore=True)
    assert sorted(sent) == ["learner/main.py", "policies/default.pt",
                            "policies/generalist_v6.pt"]
    res = run_script("submit.sh", "--dry-run", "--", "--init-from", "policies/default.pt")
    assert res.returncode == 0, res.stderr
    assert shlex.split(res.stdout)[-2:] == ["--init-from", "policies/default.pt"]


def test_submit_entrypoint_override_keeps_shell_quoting():
    argv = submit_dry_run(ENTRYPOINT="python -c 'print(1)'")
    assert argv[argv.index("--") + 1 :] == ["python", "-c", "print(1)"]


def test_readme_covers_every_file_and_security():
    readme = (DEPLOY / "README.md").read_text()
    assert re.search(r"^## Security", readme, re.M)
    for rel in (
        "start-head.sh",
        "start-worker.sh",
        "stop-node.sh",
        "submit.sh",
        "cluster.yaml",
        "kuberay/raycluster.yaml",
        "kuberay/rayjob.yaml",
        "Dockerfile",
    ):
        assert rel in readme, f"deploy/README.md does not mention {rel}"
    for fact in ("weights_only=True", "msgpack", "127.0.0.1", "RAY_AUTH_MODE=token"):
        assert fact in readme, fact


# --- the commands deploy/README.md shows -------------------------------------------


def readme_commands(path: Path = DEPLOY / "README.md") -> list[list[str]]:
    """Every command line of a Markdown file's ``bash`` blocks (deploy/README.md's by
    default), as words, with leading VAR=value assignments dropped and ``&&`` / ``&`` / ``|``
    splitting one line into several."""
    text = path.read_text()
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            cmd: list[str] = []
            for w in [*words, "&&"]:
                if w in ("&&", "&", "|", ";"):
                    while cmd and re.fullmatch(r"[A-Z_]+=.*", cmd[0]):
                        cmd.pop(0)
                    if cmd:
                        out.append(cmd)
                    cmd = []
                else:
                    cmd.append(w)
    return out


def flags_of(words: list[str]) -> list[str]:
    """The long flags a command line uses, up to a ``--`` (``--x=v`` counts as ``--x``)."""
    words = words[: words.index("--")] if "--" in words else words
    return [w.split("=", 1)[0] for w in words if w.startswith("--") and len(w) > 2]


def check_learner_args(args: list[str], where: str) -> None:
    from learner.main import build_parser

    try:
        build_parser().parse_args(args)
    except SystemExit as e:
        pytest.fail(f"{where}: learner.main refuses {args} (exit {e.code})")


def test_readme_shows_commands_of_each_kind():
    firsts = {c[0] for c in readme_commands()}
    assert {"python", "ray", "deploy/start-head.sh", "deploy/submit.sh"} <= firsts


def test_every_python_ray_and_script_command_in_the_readme_parses():
    """Each python -m learner.main line parses with the learner's own parser; each ray line's
    subcommand has every flag it uses (its --help says so); each deploy script knows its
    flags, and submit.sh --dry-run builds the job for the learner arguments shown."""
    ray_bin = Path(sys.executable).parent / "ray"
    helps: dict[tuple[str, ...], str] = {}

    def help_of(argv: list[str]) -> str:
        key = tuple(argv)
        if key not in helps:
            res = subprocess.run([*argv, "--help"], capture_output=True, text=True, timeout=120,
                                 env=script_env())
            assert res.returncode == 0, f"{' '.join(argv)} --help: {res.stderr[-2000:]}"
            helps[key] = res.stdout
        return helps[key]

    checked = 0
    for cmd in readme_commands():
        where = "deploy/README.md: " + " ".join(cmd)
        if cmd[:3] == ["python", "-m", "learner.main"]:
            check_learner_args(cmd[3:], where)
        elif cmd[0] == "ray":
            sub = [w for w in cmd[1:3] if re.fullmatch(r"[a-z][a-z-]*", w)]
            try:
                text = help_of([str(ray_bin), *sub])
            except AssertionError:
                sub = sub[:1]
                text = help_of([str(ray_bin), *sub])
            for flag in flags_of(cmd):
                assert re.search(rf"{re.escape(flag)}\b", text), f"{where}: no {flag}"
        elif cmd[0].startswith("deploy/") and cmd[0].endswith(".sh"):
            text = run_script(Path(cmd[0]).name, "--help").stdout
            for flag in flags_of(cmd[1:]):
                assert flag in text, f"{where}: {cmd[0]} --help has no {flag}"
            if cmd[0] == "deploy/submit.sh":
                args = [w for w in cmd[1:] if w != "--dry-run"]
                res = run_script("submit.sh", "--dry-run", *args)
                assert res.returncode == 0, f"{where}: {res.stderr}"
                check_learner_args(shlex.split(res.stdout)[1:][
                    shlex.split(res.stdout)[1:].index("learner.main") + 1:], where)
        else:
            continue  # pip, kubectl, docker, scp, mkdir: other machines' tools
        checked += 1
    assert checked >= 8, checked


# --- a real two-node cluster on one machine ---------------------------------------


def free_port_block(n: int) -> int:
    """First port of n consecutive ports that are free now, below the ephemeral range."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 32000 - n)
        try:
            socks = []
            for port in range(base, base + n):
                s = socket.socket()
                socks.append(s)
                s.bind(("0.0.0.0", port))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError(f"no block of {n} free ports found")


def node_ports(base: int, head: bool) -> dict[str, str]:
    names = [
        "OBJECT_MANAGER_PORT",
        "NODE_MANAGER_PORT",
        "DASHBOARD_AGENT_LISTEN_PORT",
        "DASHBOARD_AGENT_GRPC_PORT",
        "RUNTIME_ENV_AGENT_PORT",
        "METRICS_EXPORT_PORT",
    ]
    if head:
        names += ["GCS_PORT", "DASHBOARD_PORT", "RAY_CLIENT_SERVER_PORT"]
    ports = {name: str(base + i) for i, name in enumerate(names)}
    ports["MIN_WORKER_PORT"] = str(base + 10)
    ports["MAX_WORKER_PORT"] = str(base + 29)
    return ports


def live_pids(pgid: int) -> list[int]:
    """Processes of a group that have not exited (zombies excluded)."""
    out = subprocess.run(
        ["ps", "-e", "-o", "pid=,pgid=,stat="], capture_output=True, text=True, check=True
    ).stdout
    return [
        int(p)
        for p, g, st in (ln.split()[:3] for ln in out.splitlines())
        if int(g) == pgid and not st.startswith("Z")
    ]


CHECK_CLUSTER = textwrap.dedent("""
    import json, os, sys, time
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    ray.init(address=sys.argv[1], log_to_driver=False)
    deadline = time.monotonic() + 60
    while True:
        alive = [n for n in ray.nodes() if n["Alive"]]
        if len(alive) >= 2 or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    me = ray.get_runtime_context().get_node_id()
    head = next(n for n in alive if n["NodeManagerPort"] == int(sys.argv[2]))
    worker = [n for n in alive if n["NodeID"] != head["NodeID"]]

    @ray.remote(num_cpus=1)
    def render_env():
        return {k: os.environ.get(k) for k in ("MUJOCO_GL", "LP_NUM_THREADS")}

    env = None
    if worker:
        pin = NodeAffinitySchedulingStrategy(worker[0]["NodeID"], soft=False)
        env = ray.get(render_env.options(scheduling_strategy=pin).remote(), timeout=120)
    print(json.dumps({"alive": len(alive), "worker_env": env,
                      "node_ip": head["NodeManagerAddress"]}))
""")


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_two_nodes_on_loopback_with_token_auth():
    ray_bin = Path(sys.executable).parent / "ray"
    if not ray_bin.exists() or shutil.which("setsid") is None:
        pytest.skip("needs this venv's ray executable and util-linux setsid")
    root = Path(tempfile.mkdtemp(prefix="dsw", dir="/tmp"))  # short: socket paths
    head_dir, worker_dir = root / "h", root / "w"
    token_path = root / "home" / "token"
    base = free_port_block(60)
    head_ports, worker_ports = node_ports(base, head=True), node_ports(base + 30, head=False)
    gcs = f"127.0.0.1:{head_ports['GCS_PORT']}"
    common = dict(
        HOME=str(root / "home"),
        RAY_AUTH_TOKEN="",
        RAY_AUTH_TOKEN_PATH=str(token_path),
        RAY_BIN=str(ray_bin),
        NUM_CPUS="1",
        STOP_TIMEOUT_S="10",
    )
    started: list[Path] = []
    try:
        started.append(head_dir)
        res = run_script(
            "start-head.sh",
            "--temp-dir",
            str(head_dir),
            env=script_env(**common, **head_ports),
            timeout=180,
        )
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
        # The head made the cluster's token: 32 random bytes as hex, owner-only.
        assert re.fullmatch(r"[0-9a-f]{64}", token_path.read_text())
        assert token_path.stat().st_mode & 0o077 == 0

        started.append(worker_dir)
        res = run_script(
            "start-worker.sh",
            "--temp-dir",
            str(worker_dir),
            env=script_env(**common, **worker_ports, HEAD_ADDRESS=gcs),
            timeout=180,
        )
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]

        env = script_env(**common, RAY_AUTH_MODE="token")
        res = subprocess.run(
            [sys.executable, "-c", CHECK_CLUSTER, gcs, head_ports["NODE_MANAGER_PORT"]],
            env=env,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert res.returncode == 0, res.stderr[-3000:]
        seen = json.loads(res.stdout.strip().splitlines()[-1])
        assert seen["alive"] == 2
        assert seen["worker_env"] == {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "1"}

        # A wrong token is turned away by the GCS ...
        bad = script_env(**{**common, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": "0" * 64})
        res = subprocess.run(
            [str(ray_bin), "status", "--address", gcs],
            env=bad,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode != 0 and "InvalidAuthToken" in res.stdout + res.stderr
        # ... and no token by the dashboard, which listens on loopback only.
        dash = head_ports["DASHBOARD_PORT"]
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(f"http://127.0.0.1:{dash}/api/jobs/", timeout=30)
        assert err.value.code == 401
        if not seen["node_ip"].startswith("127."):
            with pytest.raises(OSError):
                socket.create_connection((seen["node_ip"], int(dash)), timeout=5).close()
    finally:
        pgids, stops = {}, {}
        for temp_dir in reversed(started):
            pgid_file = temp_dir / "depthswarm-node.pgid"
            if not pgid_file.exists():
                continue
            pgids[temp_dir] = int(pgid_file.read_text())
            stop = subprocess.run(
                [str(DEPLOY / "stop-node.sh"), str(temp_dir)],
                env=script_env(**common),
                capture_output=True,
                text=True,
                timeout=60,
            )
            stops[str(temp_dir)] = (stop.returncode, stop.stderr.strip())
        leftover = {str(d): live_pids(g) for d, g in pgids.items() if live_pids(g)}
        for pids in leftover.values():
            for pid in pids:
                os.kill(pid, 9)
        shutil.rmtree(root, ignore_errors=True)
    assert not leftover, f"stop-node.sh left processes running: {leftover}"
    assert all(rc == 0 for rc, _ in stops.values()), stops
