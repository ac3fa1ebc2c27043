"""Write docs/config-reference.md, every training config key with its help, from learner/config.py.

    python docs/make_config_reference.py            # write the page
    python docs/make_config_reference.py --check    # exit 1 when the page is out of date

The keys and their help come from ``learner.config.all_keys()`` (what ``python -m learner.main
--list-keys`` prints), the defaults from the two presets, ``learner.config.preset("default")``
and ``preset("paper")``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "config-reference.md"
SECTION_TEXT = {
    "ppo": "The PPO update and the network.",
    "rollout": "The rollout actors: how many, how much each collects, how stale a batch may be.",
    "env": "The training environment: the scene, the curriculum, episode ends.",
    "env.reward": "The reward's terms and weights (`envsim.RewardConfig`).",
    "env.camera": "The depth camera or camera rig and its sensor noise (`envsim.CameraConfig`).",
    "run": "The run: its directory, budget, seed, checkpoints and validation.",
}


def _value(d: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        d = d[part]
    return d


def _fmt(v: Any) -> str:
    if v is None:
        text = "none"
    elif isinstance(v, bool):
        text = "true" if v else "false"
    elif isinstance(v, str):
        text = json.dumps(v)
    elif isinstance(v, (dict, list)):
        text = json.dumps(v, sort_keys=True) if v else ("{}" if isinstance(v, dict) else "[]")
    else:
        text = repr(v)
    return "`" + text.replace("|", "\\|") + "`"


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def render() -> str:
    sys.path.insert(0, str(ROOT))
    from learner import config

    default = config.to_dict(config.preset("default"))
    paper = config.to_dict(config.preset("paper"))
    keys = config.all_keys()
    lines = [
        "# Config reference",
        "",
        "<!-- Written by `python docs/make_config_reference.py` from `learner/config.py`; "
        "edit the field help there, not this page. -->",
        "",
        "Every key of a training config, with the defaults of the two presets and the help "
        "`python -m learner.main --list-keys` prints. Set one with `--set SECTION.KEY=VALUE` "
        "(a TOML value) or in a `--config` TOML file under `[SECTION]`; layering is preset < "
        "file < flags < `--set`, and every value is checked before anything starts. "
        f"{len(keys)} keys.",
    ]
    section = None
    for key, help_ in keys:
        sec = key.rsplit(".", 1)[0]
        if sec != section:
            section = sec
            lines += ["", f"## `{sec}`", ""]
            if sec in SECTION_TEXT:
                lines += [SECTION_TEXT[sec], ""]
            lines += ["| key | default | paper | help |", "| --- | --- | --- | --- |"]
        lines.append(f"| `{key}` | {_fmt(_value(default, key))} | {_fmt(_value(paper, key))} "
                     f"| {_cell(help_)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true",
                   help="exit 1 when docs/config-reference.md differs from what would be written")
    args = p.parse_args(argv)
    text = render()
    if args.check:
        if not OUT.exists() or OUT.read_text() != text:
            print(f"{OUT.relative_to(ROOT)} is out of date: "
                  "run python docs/make_config_reference.py")
            return 1
        print(f"{OUT.relative_to(ROOT)} is up to date")
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT.relative_to(ROOT)} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
