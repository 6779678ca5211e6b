"""One module per `wcd` verb: ``add_arguments(parser)`` and ``run(args) -> int``."""
