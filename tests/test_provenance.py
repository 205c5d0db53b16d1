"""`advo.pipeline.cache.provenance`: the training-input record of a VO checkpoint against a run's cache identity."""
from advo.pipeline.cache.provenance import ORACLE_KIND, mismatches, training_inputs

RESNET = {"encoder": "resnet18", "num_scales": 4, "max_disparity": 0.3}


def _identity(**over):
    ident = {"format": "advo-disparity-cache", "version": 3, "checkpoint_sha256": "ab" * 32,
             "depth_config": {"model": RESNET, "train": {"epochs": 16}}, "output_size": [320, 96],
             "post_process": True, "precision": "bf16"}
    return {**ident, **over}


def test_record_keeps_what_made_the_disparities():
    rec = training_inputs(_identity(), "disp-abababababab-320x96-pp-bf16")
    assert rec == {"kind": "disparity-cache", "cache": "disp-abababababab-320x96-pp-bf16", "checkpoint_sha256": "ab" * 32,
                   "depth_model": RESNET, "post_process": True, "output_size": [320, 96], "precision": "bf16"}


def test_same_making_is_quiet_even_from_another_file_or_precision():
    # the shipped depth.pt is an fp16 export of the training checkpoint: another sha, the same net
    trained = training_inputs(_identity())
    assert mismatches(trained, _identity(checkpoint_sha256="cd" * 32, precision="fp32")) == []


def test_each_difference_is_one_sentence():
    trained = training_inputs(_identity())
    (pp,) = mismatches(trained, _identity(post_process=False))
    assert "trained on post-processed disparities, this run's are not post-processed (drop --no-post-process)" in pp
    (pp_back,) = mismatches(training_inputs(_identity(post_process=False)), _identity())
    assert "(add --no-post-process)" in pp_back
    (arch,) = mismatches(trained, _identity(depth_config={"model": {**RESNET, "encoder": "lite"}}))
    assert "another depth architecture (encoder: resnet18 -> lite)" in arch
    (size,) = mismatches(trained, _identity(output_size=[640, 192]))
    assert "trained on 320x96 disparities, this run's are 640x192" in size
    assert len(mismatches(trained, _identity(post_process=False, output_size=[640, 192]))) == 2


def test_oracle_nets_are_told_and_unrecorded_ones_are_not():
    (oracle,) = mismatches({"kind": ORACLE_KIND}, _identity())
    assert "exact disparities" in oracle
    assert mismatches(None, _identity()) == [] and mismatches({}, _identity()) == []
