// cuae::Client: the C++ client of cuae-serve for planners (the same contract as clients/grpc_client.py).
//
// One channel per Client, reused by every call. Every unary call has a deadline (the whole call, retries
// included) and retries UNAVAILABLE (server warming up, draining, restarting, or a balancer without a live
// replica) with capped exponential backoff: base, 2 base, 4 base, ... up to backoff_max, no jitter. Other status
// codes come back at once with the server's message (INVALID_ARGUMENT names the field). A PredictStream is one
// planner's stream: a response per scene, in order; it is not retried (open a new one).
#pragma once

#include <chrono>
#include <memory>
#include <string>

#include <grpcpp/grpcpp.h>

#include "cuae_proto/v1/predictor.grpc.pb.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace cuae {

namespace pb = ::cuae_proto::v1;

struct ClientOptions {
  std::string target = "127.0.0.1:50051";
  std::chrono::milliseconds timeout{5000};        // default deadline of one call, retries included
  int retries = 4;                                // extra attempts on UNAVAILABLE
  std::chrono::milliseconds backoff{50};          // first wait; doubles per retry
  std::chrono::milliseconds backoff_max{1000};
  int max_message_bytes = 16 * 1024 * 1024;
  int keepalive_time_ms = 60000;                  // no lower than the server's min_client_ping_interval_ms
  // TLS: set tls_ca_pem (PEM text) to verify the server; tls_cert_pem + tls_key_pem for mutual TLS
  std::string tls_ca_pem;
  std::string tls_cert_pem;
  std::string tls_key_pem;
  std::string tls_server_name;                    // override the name checked in the server certificate
};

// Waits before retry 1..retries (deterministic, as the Python client's backoff_delays).
std::chrono::milliseconds BackoffDelay(const ClientOptions& options, int retry_index);

// Reads a whole file (for the TLS PEMs); throws std::runtime_error naming the file.
std::string ReadFile(const std::string& path);

class PredictStream {
 public:
  // Sends one scene; false when the stream is broken (call Finish for the status).
  bool Send(const pb::Scene& scene);
  // Receives the response to the next scene sent; false at the end of the stream or on error.
  bool Receive(pb::PredictTrajectoriesResponse* response);
  // Half-closes and returns the stream's final status.
  grpc::Status Finish();

 private:
  friend class Client;
  PredictStream() = default;
  std::unique_ptr<grpc::ClientContext> context_;
  std::unique_ptr<grpc::ClientReaderWriter<pb::PredictTrajectoriesRequest, pb::PredictTrajectoriesResponse>> rw_;
  bool closed_ = false;
};

class Client {
 public:
  explicit Client(ClientOptions options = {});

  const ClientOptions& options() const { return options_; }

  // Unary calls; timeout <= 0 uses options().timeout.
  grpc::Status Predict(const pb::Scene& scene, pb::PredictTrajectoriesResponse* response,
                       std::chrono::milliseconds timeout = std::chrono::milliseconds{0});
  grpc::Status GetModelInfo(pb::ModelInfo* info, std::chrono::milliseconds timeout = std::chrono::milliseconds{0});
  // grpc.health.v1 Check: status_name is "SERVING", "NOT_SERVING", ... when the call is OK.
  grpc::Status Health(std::string* status_name, const std::string& service = "",
                      std::chrono::milliseconds timeout = std::chrono::milliseconds{0});
  // Polls Health until SERVING; false after `timeout`.
  bool WaitUntilServing(std::chrono::milliseconds timeout);

  // One planner stream (deadline: the stream's whole life; <= 0: none).
  std::unique_ptr<PredictStream> OpenPredictStream(std::chrono::milliseconds timeout = std::chrono::milliseconds{0});

 private:
  template <typename Request, typename Response, typename Method>
  grpc::Status CallWithRetry(Method method, const Request& request, Response* response,
                             std::chrono::milliseconds timeout);

  ClientOptions options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<pb::TrajectoryPredictor::Stub> trajectory_;
  std::unique_ptr<::grpc::health::v1::Health::Stub> health_;
};

}  // namespace cuae
