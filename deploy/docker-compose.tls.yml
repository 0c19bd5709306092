# Override for exposing the gRPC service beyond this host: TLS (mutual TLS when ca.pem is present and
# CUAE_TLS_CLIENT_CA is set), published on all interfaces. The REST demo and Prometheus stay on 127.0.0.1.
#   CUAE_CERTS_DIR=./certs docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.tls.yml up
# ./certs holds server.pem (certificate chain) and server.key; the healthcheck verifies against that chain.
services:
  grpc:
    volumes:
      - ${CUAE_BUNDLES_DIR:-../bundles}:/bundles:ro
      - ${CUAE_CERTS_DIR:-./certs}:/certs:ro
    environment:
      CUAE_TLS_CERT: /certs/server.pem
      CUAE_TLS_KEY: /certs/server.key
    ports: !override
      - "0.0.0.0:50051:50051"
      - "127.0.0.1:9464:9464"
    healthcheck:
      # the real client over TLS, verifying the server against its own chain (the name must be in its SAN)
      test: ["CMD", "python", "-c", "from pathlib import Path; from clients.grpc_client import ClientConfig, CuaeClient; import sys; sys.exit(CuaeClient(ClientConfig('127.0.0.1:50051', tls_ca=Path('/certs/server.pem'), tls_server_name='localhost')).health(timeout_s=3) != 'SERVING')"]
