// cuae_predict: a scene from a CSV of agent states -> a running cuae-serve -> the modes and their probabilities.
//
//   cuae_predict --server 127.0.0.1:50051 --csv scene.csv [--targets a0,a1] [--map-id ID] [--scene-id ID]
//                [--timeout-ms 5000] [--stream N] [--tls-ca ca.pem [--tls-cert c.pem --tls-key k.pem]]
//                [--tls-server-name NAME]
// Prints one line per mode, then, last, one JSON line with every mode's probability and points (17 significant
// digits: the exact doubles). --stream N sends the scene N times over one PredictStream instead of Predict.
// Exit codes: 0 success, 1 the call failed (status printed), 2 bad input (message names the flag or CSV line).
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "cuae/client.h"
#include "cuae/scene_csv.h"

namespace {

struct Args {
  std::string server = "127.0.0.1:50051";
  std::string csv;
  std::string targets;
  std::string map_id;
  std::string scene_id;
  long timeout_ms = 5000;
  int stream = 0;
  std::string tls_ca, tls_cert, tls_key, tls_server_name;
};

[[noreturn]] void Usage(const std::string& message) {
  std::cerr << "error: " << message << "\n"
            << "usage: cuae_predict --server HOST:PORT --csv FILE [--targets ID,...] [--map-id ID] [--scene-id ID]\n"
            << "                    [--timeout-ms MS] [--stream N] [--tls-ca PEM] [--tls-cert PEM --tls-key PEM]\n"
            << "                    [--tls-server-name NAME]\n";
  std::exit(2);
}

long Integer(const std::string& flag, const std::string& text, long min) {
  char* end = nullptr;
  const long value = std::strtol(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0' || value < min) Usage(flag + ": expected an integer >= " + std::to_string(min));
  return value;
}

Args Parse(int argc, char** argv) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "-h" || flag == "--help") {
      std::cout << "cuae_predict: call cuae-serve with a scene from a CSV of agent states\n"
                   "CSV header: agent_id,agent_type,length_m,width_m,t_s,x_m,y_m,heading_rad,speed_mps\n";
      std::exit(0);
    }
    if (i + 1 >= argc) Usage(flag + ": missing value");
    const std::string value = argv[++i];
    if (flag == "--server") a.server = value;
    else if (flag == "--csv") a.csv = value;
    else if (flag == "--targets") a.targets = value;
    else if (flag == "--map-id") a.map_id = value;
    else if (flag == "--scene-id") a.scene_id = value;
    else if (flag == "--timeout-ms") a.timeout_ms = Integer(flag, value, 1);
    else if (flag == "--stream") a.stream = static_cast<int>(Integer(flag, value, 1));
    else if (flag == "--tls-ca") a.tls_ca = value;
    else if (flag == "--tls-cert") a.tls_cert = value;
    else if (flag == "--tls-key") a.tls_key = value;
    else if (flag == "--tls-server-name") a.tls_server_name = value;
    else Usage("unknown flag " + flag);
  }
  if (a.csv.empty()) Usage("--csv is required");
  if (a.tls_cert.empty() != a.tls_key.empty()) Usage("--tls-cert and --tls-key go together");
  return a;
}

std::string Quote(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += c;
  }
  return out + "\"";
}

std::string Exact(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

void Print(const cuae::pb::PredictTrajectoriesResponse& resp) {
  std::cout << resp.scene_id() << ": " << resp.agents_size() << " agents, model " << resp.model().name() << " "
            << resp.model().bundle_hash() << ", method " << resp.method() << ", compute " << resp.timing().compute_us()
            << " us\n";
  std::ostringstream json;
  json << "{\"scene_id\": " << Quote(resp.scene_id()) << ", \"bundle_hash\": " << Quote(resp.model().bundle_hash())
       << ", \"method\": " << Quote(resp.method()) << ", \"agents\": [";
  for (int a = 0; a < resp.agents_size(); ++a) {
    const auto& agent = resp.agents(a);
    json << (a ? ", " : "") << "{\"agent_id\": " << Quote(agent.agent_id()) << ", \"modes\": [";
    for (int k = 0; k < agent.modes_size(); ++k) {
      const auto& mode = agent.modes(k);
      const auto& last = mode.points(mode.points_size() - 1);
      std::printf("  agent %6s mode %d: p=%.3f final (%.2f, %.2f) m at t=%.1f s\n", agent.agent_id().c_str(), k,
                  mode.probability(), last.x_m(), last.y_m(), last.t_s());
      json << (k ? ", " : "") << "{\"probability\": " << Exact(mode.probability()) << ", \"xy_m\": [";
      for (int p = 0; p < mode.points_size(); ++p) {
        json << (p ? ", " : "") << "[" << Exact(mode.points(p).x_m()) << ", " << Exact(mode.points(p).y_m()) << "]";
      }
      json << "]}";
    }
    json << "]}";
  }
  json << "]}";
  std::fflush(stdout);
  std::cout << json.str() << std::endl;
}

}  // namespace

int main(int argc, char** argv) {
  const Args args = Parse(argc, argv);
  cuae::pb::Scene scene;
  cuae::ClientOptions options;
  try {
    scene = cuae::SceneFromCsv(args.csv);
    if (!args.tls_ca.empty()) options.tls_ca_pem = cuae::ReadFile(args.tls_ca);
    if (!args.tls_cert.empty()) {
      options.tls_cert_pem = cuae::ReadFile(args.tls_cert);
      options.tls_key_pem = cuae::ReadFile(args.tls_key);
    }
  } catch (const std::runtime_error& e) {
    Usage(e.what());
  }
  std::stringstream ids(args.targets);
  for (std::string id; std::getline(ids, id, ',');) {
    if (!id.empty()) scene.add_target_ids(id);
  }
  if (!args.map_id.empty()) scene.mutable_map()->set_map_id(args.map_id);
  scene.set_scene_id(args.scene_id.empty() ? args.csv : args.scene_id);
  options.target = args.server;
  options.timeout = std::chrono::milliseconds{args.timeout_ms};
  options.tls_server_name = args.tls_server_name;
  cuae::Client client(options);

  if (args.stream > 0) {
    auto stream = client.OpenPredictStream(std::chrono::milliseconds{args.timeout_ms});
    cuae::pb::PredictTrajectoriesResponse resp;
    for (int i = 0; i < args.stream; ++i) {
      scene.mutable_header()->set_seq(static_cast<uint64_t>(i));
      if (!stream->Send(scene) || !stream->Receive(&resp)) break;
      if (i + 1 == args.stream) Print(resp);
    }
    const grpc::Status status = stream->Finish();
    if (!status.ok()) {
      std::cout << "error: " << args.server << ": " << status.error_code() << ": " << status.error_message() << "\n";
      return 1;
    }
    return 0;
  }
  cuae::pb::PredictTrajectoriesResponse resp;
  const grpc::Status status = client.Predict(scene, &resp);
  if (!status.ok()) {
    std::cout << "error: " << args.server << ": code " << status.error_code() << ": " << status.error_message()
              << "\n";
    return 1;
  }
  Print(resp);
  return 0;
}
