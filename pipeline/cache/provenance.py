"""What a disparity VO net was trained on, and whether a run feeds it disparities made the same way.

`training_inputs(identity)` is the record `advo vo train` stores in the VO checkpoint (``state["inputs"]``,
`advo.vo.train.train`) from the cache it trained on; `mismatches(trained, identity)` compares that record with
the cache a run (``advo run``) is about to feed the net, in sentences for the log. A VO net reads motion
from the disparity maps it saw in training: Godard's post-processing smooths edges and halves the
left-border artefact, another depth architecture gives other maps, so either change costs accuracy
without any error being raised.
"""
from __future__ import annotations

import logging
from typing import Any

KIND = "disparity-cache"
ORACLE_KIND = "oracle-disparity"  # exact disparity of the synthetic world (`advo.pipeline.sources.oracle`)


def training_inputs(identity: dict[str, Any], name: str = "") -> dict[str, Any]:
    """The parts of a cache identity (``cache.json``) that say how its disparities were made."""
    depth_model = (identity.get("depth_config") or {}).get("model")
    return {"kind": KIND, "cache": name, "checkpoint_sha256": identity.get("checkpoint_sha256"),
            "depth_model": dict(depth_model) if isinstance(depth_model, dict) else None,
            "post_process": bool(identity.get("post_process")), "output_size": list(identity.get("output_size") or []),
            "precision": identity.get("precision")}


def mismatches(trained: dict[str, Any] | None, identity: dict[str, Any]) -> list[str]:
    """Ways the cache ``identity`` differs from the ``trained`` record that matter to the VO net; [] when
    they agree or when nothing was recorded (checkpoints of earlier releases, oracle-trained nets)."""
    if trained and trained.get("kind") == ORACLE_KIND:
        return ["the VO net was trained on exact disparities of the synthetic world (--oracle), this run gives it "
                "the depth net's estimates"]
    if not trained or trained.get("kind") != KIND:
        return []
    used = training_inputs(identity)
    out = []
    if trained.get("post_process") != used["post_process"]:
        say = {True: "post-processed", False: "not post-processed"}
        out.append(f"the VO net was trained on {say[bool(trained.get('post_process'))]} disparities, this run's are "
                   f"{say[used['post_process']]}" + (" (drop --no-post-process)" if trained.get("post_process") else
                                                    " (add --no-post-process)"))
    if trained.get("depth_model") and used["depth_model"] and trained["depth_model"] != used["depth_model"]:
        keys = sorted(k for k in set(trained["depth_model"]) | set(used["depth_model"])
                      if trained["depth_model"].get(k) != used["depth_model"].get(k))
        out.append("the VO net was trained on disparities of another depth architecture ("
                   + ", ".join(f"{k}: {trained['depth_model'].get(k)} -> {used['depth_model'].get(k)}" for k in keys) + ")")
    if trained.get("output_size") and used["output_size"] and list(trained["output_size"]) != used["output_size"]:
        out.append(f"the VO net was trained on {_size(trained['output_size'])} disparities, this run's are "
                   f"{_size(used['output_size'])} (resized to the net's input)")
    return out


def warn_mismatches(trained: dict[str, Any] | None, identity: dict[str, Any], ckpt, log: logging.Logger) -> list[str]:
    """`mismatches`, each logged on ``log`` (the caller's) as a warning naming the VO checkpoint ``ckpt``."""
    found = mismatches(trained, identity)
    for problem in found:
        log.warning("%s: %s; expect a less accurate trajectory", ckpt, problem)
    return found


def _size(wh) -> str:
    return f"{wh[0]}x{wh[1]}"
