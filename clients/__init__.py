"""Clients of the prediction service: gRPC (sync + asyncio), REST, and the `cuae predict` command."""
