"""The prediction service: gRPC and REST adapters over one batched, transport-agnostic Predictor."""
