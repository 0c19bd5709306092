// cuae_autoware_demo: what a ROS 2 node does with cuae/autoware.h, on a hand-made history of TrackedObjects.
//
//   cuae_autoware_demo [--server HOST:PORT]
// Builds 10 TrackedObjects messages (0.1 s apart, frame "map": two cars and a pedestrian, constant velocity),
// prints the Scene they map to as one JSON line (protobuf JSON, proto field names), and with --server calls
// Predict and prints the PredictedObjects as one JSON line (uuid, confidences, last path pose; 17 digits).
// clients/autoware.py's tests build the same messages and check that both mappings agree.
#include <cmath>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include <google/protobuf/util/json_util.h>

#include "cuae/autoware.h"
#include "cuae/client.h"

namespace aw = cuae::autoware;

namespace {

std::vector<aw::TrackedObjects> HandMadeHistory() {
  const double x0[] = {0.0, 5.0, 10.0}, y0[] = {0.0, 3.5, -4.0}, v[] = {10.0, 8.0, 1.5}, yaw[] = {0.0, 0.05, 1.2};
  const uint8_t label[] = {aw::ObjectClassification::CAR, aw::ObjectClassification::CAR,
                           aw::ObjectClassification::PEDESTRIAN};
  std::vector<aw::TrackedObjects> history;
  for (int k = 0; k < 10; ++k) {
    aw::TrackedObjects msg;
    msg.header.frame_id = "map";
    msg.header.stamp.sec = 1700000000;
    msg.header.stamp.nanosec = static_cast<uint32_t>(k) * 100000000u;
    for (int j = 0; j < 3; ++j) {
      aw::TrackedObject obj;
      obj.object_id.uuid.fill(static_cast<uint8_t>(j + 1));
      obj.existence_probability = 1.0f;
      obj.classification.push_back({label[j], 1.0f});
      const double t = k * 0.1;
      auto& pose = obj.kinematics.pose_with_covariance.pose;
      pose.position.x = x0[j] + v[j] * std::cos(yaw[j]) * t;
      pose.position.y = y0[j] + v[j] * std::sin(yaw[j]) * t;
      pose.orientation = aw::QuaternionOfYaw(yaw[j]);
      obj.kinematics.twist_with_covariance.twist.linear.x = v[j];
      obj.shape.dimensions = j < 2 ? aw::Vector3{4.5, 1.8, 1.5} : aw::Vector3{0.6, 0.6, 1.7};
      msg.objects.push_back(obj);
    }
    history.push_back(msg);
  }
  return history;
}

std::string Exact(double value) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", value);
  return buf;
}

}  // namespace

int main(int argc, char** argv) {
  std::string server;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--server" && i + 1 < argc) {
      server = argv[++i];
    } else {
      std::cerr << "error: unknown flag " << flag << "\nusage: cuae_autoware_demo [--server HOST:PORT]\n";
      return 2;
    }
  }
  const auto history = HandMadeHistory();
  const cuae_proto::v1::Scene scene = aw::SceneFromTrackedObjects(history);
  std::string json;
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  if (!google::protobuf::util::MessageToJsonString(scene, &json, options).ok()) return 1;
  std::cout << json << std::endl;
  if (server.empty()) return 0;

  cuae::ClientOptions client_options;
  client_options.target = server;
  cuae::Client client(client_options);
  cuae_proto::v1::PredictTrajectoriesResponse response;
  const grpc::Status status = client.Predict(scene, &response);
  if (!status.ok()) {
    std::cout << "error: " << server << ": code " << status.error_code() << ": " << status.error_message() << "\n";
    return 1;
  }
  const aw::PredictedObjects predicted = aw::PredictedObjectsFrom(response, history.back());
  std::string out = "{\"frame_id\": \"" + predicted.header.frame_id + "\", \"objects\": [";
  for (size_t i = 0; i < predicted.objects.size(); ++i) {
    const auto& obj = predicted.objects[i];
    out += (i ? ", " : "") + std::string("{\"uuid\": \"") + aw::UuidHex(obj.object_id) + "\", \"paths\": [";
    for (size_t k = 0; k < obj.kinematics.predicted_paths.size(); ++k) {
      const auto& path = obj.kinematics.predicted_paths[k];
      const auto& last = path.path.back();
      out += (k ? ", " : "") + std::string("{\"confidence\": ") + Exact(path.confidence) +
             ", \"poses\": " + std::to_string(path.path.size()) + ", \"time_step_ns\": " +
             std::to_string(aw::StampNs(path.time_step)) + ", \"last\": [" + Exact(last.position.x) + ", " +
             Exact(last.position.y) + ", " + Exact(last.orientation.z) + ", " + Exact(last.orientation.w) + "]}";
    }
    out += "]}";
  }
  std::cout << out << "]}" << std::endl;
  return 0;
}
