"""The stages over files on disk, one module each, each with a typed ``main(conf) -> Path``.

- `classical_vo`: ``advo baseline``, the classical VO of `pipeline.classical` on a sequence.
"""
