#include "cuae/client.h"

#include <algorithm>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <thread>

namespace cuae {

namespace {

using Clock = std::chrono::system_clock;  // gRPC deadlines are system_clock time points

std::shared_ptr<grpc::ChannelCredentials> Credentials(const ClientOptions& o) {
  if (o.tls_ca_pem.empty()) return grpc::InsecureChannelCredentials();
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = o.tls_ca_pem;
  ssl.pem_cert_chain = o.tls_cert_pem;
  ssl.pem_private_key = o.tls_key_pem;
  return grpc::SslCredentials(ssl);
}

grpc::ChannelArguments Arguments(const ClientOptions& o) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(o.max_message_bytes);
  args.SetMaxSendMessageSize(o.max_message_bytes);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, o.keepalive_time_ms);
  if (!o.tls_server_name.empty()) args.SetSslTargetNameOverride(o.tls_server_name);
  return args;
}

std::chrono::milliseconds Or(std::chrono::milliseconds value, std::chrono::milliseconds fallback) {
  return value.count() > 0 ? value : fallback;
}

}  // namespace

std::chrono::milliseconds BackoffDelay(const ClientOptions& options, int retry_index) {
  auto delay = options.backoff;
  for (int k = 0; k < retry_index && delay < options.backoff_max; ++k) delay *= 2;
  return std::min(delay, options.backoff_max);
}

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path + ": cannot open");
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

Client::Client(ClientOptions options) : options_(std::move(options)) {
  channel_ = grpc::CreateCustomChannel(options_.target, Credentials(options_), Arguments(options_));
  trajectory_ = pb::TrajectoryPredictor::NewStub(channel_);
  health_ = ::grpc::health::v1::Health::NewStub(channel_);
}

template <typename Request, typename Response, typename Method>
grpc::Status Client::CallWithRetry(Method method, const Request& request, Response* response,
                                   std::chrono::milliseconds timeout) {
  const auto deadline = Clock::now() + Or(timeout, options_.timeout);
  for (int attempt = 0;; ++attempt) {
    grpc::ClientContext context;
    context.set_deadline(deadline);
    grpc::Status status = method(&context, request, response);
    if (status.error_code() != grpc::StatusCode::UNAVAILABLE || attempt >= options_.retries) return status;
    const auto wait = BackoffDelay(options_, attempt);
    if (Clock::now() + wait >= deadline) return status;
    std::this_thread::sleep_for(wait);
  }
}

grpc::Status Client::Predict(const pb::Scene& scene, pb::PredictTrajectoriesResponse* response,
                             std::chrono::milliseconds timeout) {
  pb::PredictTrajectoriesRequest request;
  *request.mutable_scene() = scene;
  return CallWithRetry(
      [this](grpc::ClientContext* c, const pb::PredictTrajectoriesRequest& r, pb::PredictTrajectoriesResponse* out) {
        return trajectory_->Predict(c, r, out);
      },
      request, response, timeout);
}

grpc::Status Client::GetModelInfo(pb::ModelInfo* info, std::chrono::milliseconds timeout) {
  return CallWithRetry(
      [this](grpc::ClientContext* c, const pb::GetModelInfoRequest& r, pb::ModelInfo* out) {
        return trajectory_->GetModelInfo(c, r, out);
      },
      pb::GetModelInfoRequest(), info, timeout);
}

grpc::Status Client::Health(std::string* status_name, const std::string& service, std::chrono::milliseconds timeout) {
  ::grpc::health::v1::HealthCheckRequest request;
  request.set_service(service);
  ::grpc::health::v1::HealthCheckResponse response;
  grpc::Status status = CallWithRetry(
      [this](grpc::ClientContext* c, const ::grpc::health::v1::HealthCheckRequest& r,
             ::grpc::health::v1::HealthCheckResponse* out) { return health_->Check(c, r, out); },
      request, &response, timeout);
  if (status.ok()) *status_name = ::grpc::health::v1::HealthCheckResponse::ServingStatus_Name(response.status());
  return status;
}

bool Client::WaitUntilServing(std::chrono::milliseconds timeout) {
  const auto deadline = Clock::now() + timeout;
  while (Clock::now() < deadline) {
    std::string name;
    if (Health(&name, "", std::chrono::milliseconds{1000}).ok() && name == "SERVING") return true;
    std::this_thread::sleep_for(std::chrono::milliseconds{100});
  }
  return false;
}

std::unique_ptr<PredictStream> Client::OpenPredictStream(std::chrono::milliseconds timeout) {
  std::unique_ptr<PredictStream> stream(new PredictStream());
  stream->context_ = std::make_unique<grpc::ClientContext>();
  if (timeout.count() > 0) stream->context_->set_deadline(Clock::now() + timeout);
  stream->rw_ = trajectory_->PredictStream(stream->context_.get());
  return stream;
}

bool PredictStream::Send(const pb::Scene& scene) {
  if (closed_) return false;
  pb::PredictTrajectoriesRequest request;
  *request.mutable_scene() = scene;
  return rw_->Write(request);
}

bool PredictStream::Receive(pb::PredictTrajectoriesResponse* response) { return rw_->Read(response); }

grpc::Status PredictStream::Finish() {
  if (!closed_) {
    rw_->WritesDone();
    closed_ = true;
  }
  pb::PredictTrajectoriesResponse rest;
  while (rw_->Read(&rest)) {
  }
  return rw_->Finish();
}

}  // namespace cuae
