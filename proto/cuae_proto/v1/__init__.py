"""Version 1 of the cuae-serve prediction contract (package `cuae_proto.v1`)."""
