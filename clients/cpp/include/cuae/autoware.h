// Autoware's perception messages <-> cuae-serve scenes and responses, on plain structs (no ROS dependency).
//
// The structs mirror autoware_perception_msgs/{TrackedObjects,PredictedObjects} field for field (names and
// types), so a ROS 2 node copies its messages in and out in a few lines (docs/autoware.md sketches that node).
// The mapping is the one of clients/autoware.py (tests check that both give the same scene), with its conventions:
//  - all poses in header.frame_id (one frame for the whole history, `map` from Autoware's tracker); the paths come
//    back in it; z is kept from the newest pose;
//  - the newest message's stamp is t_s = 0; older messages at (stamp - newest) s from integer nanoseconds, one
//    model step apart (ModelInfo.dt_s); only the newest `history_frames` are used;
//  - heading = quaternion yaw, speed = |twist.linear| (object frame), length/width = shape.dimensions.x/.y,
//    agent_id = UUID as 32 lowercase hex digits, agent_type from the most probable label;
//  - a predicted path is the current pose, then the model's points at time_step, 2 time_step, ...;
//    confidence = the mode's probability.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "cuae_proto/v1/predictor.pb.h"

namespace cuae {
namespace autoware {

// builtin_interfaces / std_msgs / geometry_msgs
struct Time {
  int32_t sec = 0;
  uint32_t nanosec = 0;
};
using Duration = Time;
struct Header {
  Time stamp;
  std::string frame_id;
};
struct Point {
  double x = 0, y = 0, z = 0;
};
struct Vector3 {
  double x = 0, y = 0, z = 0;
};
struct Quaternion {
  double x = 0, y = 0, z = 0, w = 1;
};
struct Pose {
  Point position;
  Quaternion orientation;
};
struct PoseWithCovariance {
  Pose pose;
  std::array<double, 36> covariance{};
};
struct Twist {
  Vector3 linear, angular;
};
struct TwistWithCovariance {
  Twist twist;
  std::array<double, 36> covariance{};
};
struct Accel {
  Vector3 linear, angular;
};
struct AccelWithCovariance {
  Accel accel;
  std::array<double, 36> covariance{};
};

// autoware_perception_msgs
struct ObjectClassification {
  static constexpr uint8_t UNKNOWN = 0, CAR = 1, TRUCK = 2, BUS = 3, TRAILER = 4, MOTORCYCLE = 5, BICYCLE = 6,
                           PEDESTRIAN = 7;
  uint8_t label = UNKNOWN;
  float probability = 0.f;
};
struct Shape {
  static constexpr uint8_t BOUNDING_BOX = 0, CYLINDER = 1, POLYGON = 2;
  uint8_t type = BOUNDING_BOX;
  std::vector<Point> footprint;  // geometry_msgs/Polygon points (float32 there)
  Vector3 dimensions;            // x = length, y = width, z = height
};
struct UUID {
  std::array<uint8_t, 16> uuid{};
};
struct TrackedObjectKinematics {
  PoseWithCovariance pose_with_covariance;
  TwistWithCovariance twist_with_covariance;
  AccelWithCovariance acceleration_with_covariance;
  uint8_t orientation_availability = 0;
  bool is_stationary = false;
};
struct TrackedObject {
  UUID object_id;
  float existence_probability = 1.f;
  std::vector<ObjectClassification> classification;
  TrackedObjectKinematics kinematics;
  Shape shape;
};
struct TrackedObjects {
  Header header;
  std::vector<TrackedObject> objects;
};
struct PredictedPath {
  std::vector<Pose> path;
  Duration time_step;
  float confidence = 0.f;
};
struct PredictedObjectKinematics {
  PoseWithCovariance initial_pose_with_covariance;
  TwistWithCovariance initial_twist_with_covariance;
  AccelWithCovariance initial_acceleration_with_covariance;
  std::vector<PredictedPath> predicted_paths;
};
struct PredictedObject {
  UUID object_id;
  float existence_probability = 1.f;
  std::vector<ObjectClassification> classification;
  PredictedObjectKinematics kinematics;
  Shape shape;
};
struct PredictedObjects {
  Header header;
  std::vector<PredictedObject> objects;
};

inline int64_t StampNs(const Time& t) { return int64_t{t.sec} * 1000000000LL + int64_t{t.nanosec}; }

inline std::string UuidHex(const UUID& id) {
  std::string out;
  char buf[3];
  for (uint8_t b : id.uuid) {
    std::snprintf(buf, sizeof buf, "%02x", b);
    out += buf;
  }
  return out;
}

inline double YawOf(const Quaternion& q) {
  return std::atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z));
}

inline Quaternion QuaternionOfYaw(double yaw_rad) {
  Quaternion q;
  q.z = std::sin(0.5 * yaw_rad);
  q.w = std::cos(0.5 * yaw_rad);
  return q;
}

inline std::string AgentTypeOf(const std::vector<ObjectClassification>& classification) {
  if (classification.empty()) return "unknown";
  size_t best = 0;
  for (size_t i = 1; i < classification.size(); ++i) {
    if (classification[i].probability > classification[best].probability) best = i;  // first maximum, as max()
  }
  switch (classification[best].label) {
    case ObjectClassification::CAR: return "car";
    case ObjectClassification::TRUCK:
    case ObjectClassification::TRAILER: return "truck";
    case ObjectClassification::BUS: return "bus";
    case ObjectClassification::MOTORCYCLE: return "motorcycle";
    case ObjectClassification::BICYCLE: return "bicycle";
    case ObjectClassification::PEDESTRIAN: return "pedestrian";
    case ObjectClassification::UNKNOWN: return "unknown";
    default: throw std::invalid_argument("classification.label: unknown label " +
                                         std::to_string(int{classification[best].label}) + " (0..7)");
  }
}

// A history of TrackedObjects (oldest first) -> a Scene; throws std::invalid_argument naming the message.
inline cuae_proto::v1::Scene SceneFromTrackedObjects(const std::vector<TrackedObjects>& history,
                                                     size_t history_frames = 10, const std::string& map_id = "",
                                                     uint64_t seq = 0) {
  if (history.empty()) throw std::invalid_argument("tracked_objects: empty history");
  const size_t first = history.size() > history_frames ? history.size() - history_frames : 0;
  const TrackedObjects& newest = history.back();
  const int64_t now_ns = StampNs(newest.header.stamp);
  cuae_proto::v1::Scene scene;
  std::map<std::string, int> index;
  for (size_t k = first; k < history.size(); ++k) {
    const auto& msg = history[k];
    const std::string where = "tracked_objects[" + std::to_string(k) + "]";
    if (msg.header.frame_id != newest.header.frame_id) {
      throw std::invalid_argument(where + ".header.frame_id: " + msg.header.frame_id + ", expected " +
                                  newest.header.frame_id + " (one frame for the whole history)");
    }
    const int64_t t_ns = StampNs(msg.header.stamp);
    if (t_ns > now_ns) throw std::invalid_argument(where + ".header.stamp: after the newest message's");
    const double t_s = static_cast<double>(t_ns - now_ns) / 1e9;
    for (const auto& obj : msg.objects) {
      const std::string id = UuidHex(obj.object_id);
      auto it = index.find(id);
      cuae_proto::v1::Agent* agent;
      if (it == index.end()) {
        index[id] = scene.agents_size();
        agent = scene.add_agents();
        agent->set_agent_id(id);
      } else {
        agent = scene.mutable_agents(it->second);
      }
      agent->set_agent_type(AgentTypeOf(obj.classification));  // newest wins
      agent->set_length_m(obj.shape.dimensions.x);
      agent->set_width_m(obj.shape.dimensions.y);
      const auto& pose = obj.kinematics.pose_with_covariance.pose;
      const auto& lin = obj.kinematics.twist_with_covariance.twist.linear;
      auto* s = agent->add_states();
      s->set_t_s(t_s);
      s->set_x_m(pose.position.x);
      s->set_y_m(pose.position.y);
      s->set_heading_rad(YawOf(pose.orientation));
      s->set_speed_mps(std::sqrt(lin.x * lin.x + lin.y * lin.y));
    }
  }
  auto* header = scene.mutable_header();
  header->set_stamp_ns(now_ns);
  header->set_frame_id(newest.header.frame_id);
  header->set_seq(seq);
  scene.set_scene_id("autoware@" + std::to_string(now_ns));
  if (!map_id.empty()) scene.mutable_map()->set_map_id(map_id);
  return scene;
}

inline Duration DurationOf(double seconds) {
  const int64_t ns = std::llround(seconds * 1e9);
  Duration d;
  d.sec = static_cast<int32_t>(ns / 1000000000LL);
  d.nanosec = static_cast<uint32_t>(ns % 1000000000LL);
  return d;
}

// A response to the scene of `newest` -> PredictedObjects (the objects keep their id, class, shape, kinematics).
inline PredictedObjects PredictedObjectsFrom(const cuae_proto::v1::PredictTrajectoriesResponse& response,
                                             const TrackedObjects& newest) {
  std::map<std::string, const TrackedObject*> by_id;
  for (const auto& o : newest.objects) by_id[UuidHex(o.object_id)] = &o;
  PredictedObjects out;
  out.header = newest.header;
  for (const auto& agent : response.agents()) {
    auto it = by_id.find(agent.agent_id());
    if (it == by_id.end()) {
      throw std::invalid_argument("response.agents: " + agent.agent_id() + " is not an object of the newest message");
    }
    const TrackedObject& tracked = *it->second;
    PredictedObject obj;
    obj.object_id = tracked.object_id;
    obj.existence_probability = tracked.existence_probability;
    obj.classification = tracked.classification;
    obj.shape = tracked.shape;
    obj.kinematics.initial_pose_with_covariance = tracked.kinematics.pose_with_covariance;
    obj.kinematics.initial_twist_with_covariance = tracked.kinematics.twist_with_covariance;
    obj.kinematics.initial_acceleration_with_covariance = tracked.kinematics.acceleration_with_covariance;
    const Pose& now = tracked.kinematics.pose_with_covariance.pose;
    for (const auto& mode : agent.modes()) {
      PredictedPath path;
      path.time_step = DurationOf(response.time_step_s());
      path.confidence = static_cast<float>(mode.probability());
      path.path.push_back(now);
      for (const auto& p : mode.points()) {
        Pose pose;
        pose.position.x = p.x_m();
        pose.position.y = p.y_m();
        pose.position.z = now.position.z;
        pose.orientation = QuaternionOfYaw(p.heading_rad());
        path.path.push_back(pose);
      }
      obj.kinematics.predicted_paths.push_back(std::move(path));
    }
    out.objects.push_back(std::move(obj));
  }
  return out;
}

}  // namespace autoware
}  // namespace cuae
