"""The `cuae` subcommands, one module per command (configure(parser) / run(args) -> int).

The top layer: only these modules parse arguments or print the final JSON line. `train`, `fit-mixture` and
`evaluate` delegate image configs / bundles to `image_<command>` (each with run(args) and configure_extra(parser)
for the image-only flags; `configure` adds the common flags too, so a module can also be driven on its own).
`model_flags` and `image_flags` hold the flags and input checks these commands share.
"""
