"""Image-domain implementations of `cuae train`, `cuae fit-mixture` and `cuae evaluate`.

model.commands delegates here when the config name starts with "celeba"/"image" or the bundle's domain is "image".
Each module exposes run(args) -> int and configure_extra(parser) for the image-only flags; `configure` adds the
common flags too, so a module can also be driven on its own (tests).
"""
