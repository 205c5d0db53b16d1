"""One module per `advo` subcommand.

Each module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``. Modules
import only the standard library at top level; heavy imports (torch, open3d, cv2) go inside ``run`` so
that ``advo SUB --help`` answers instantly.
"""
