"""cuae-serve wire contract (generated protobuf/gRPC stubs; regenerate with `python proto/generate.py`)."""
