// A scene from a CSV of agent states, one row per state (the format cuae_predict reads):
//   agent_id,agent_type,length_m,width_m,t_s,x_m,y_m,heading_rad,speed_mps
// t_s relative to the scene's current time (0 = now, history negative), positions in the map frame.
// Agents keep the order of their first row. Errors throw std::runtime_error naming the file, line and column.
#pragma once

#include <string>

#include "cuae_proto/v1/predictor.pb.h"

namespace cuae {

cuae_proto::v1::Scene SceneFromCsv(const std::string& path);
cuae_proto::v1::Scene SceneFromCsvText(const std::string& text, const std::string& name = "<csv>");

}  // namespace cuae
