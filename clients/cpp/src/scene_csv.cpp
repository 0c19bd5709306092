#include "cuae/scene_csv.h"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <map>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "cuae/client.h"

namespace cuae {

namespace {

const std::vector<std::string> kColumns = {"agent_id", "agent_type", "length_m", "width_m", "t_s",
                                           "x_m",      "y_m",        "heading_rad", "speed_mps"};

std::vector<std::string> Split(const std::string& line) {
  std::vector<std::string> out;
  std::string cell;
  std::istringstream in(line);
  while (std::getline(in, cell, ',')) out.push_back(cell);
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

std::string Trim(std::string s) {
  while (!s.empty() && (s.back() == '\r' || s.back() == ' ')) s.pop_back();
  size_t i = 0;
  while (i < s.size() && s[i] == ' ') ++i;
  return s.substr(i);
}

// strtod is correctly rounded, as Python's float(): the same text gives the same double in both clients
double Number(const std::string& cell, const std::string& where) {
  if (cell.empty()) throw std::runtime_error(where + ": empty");
  errno = 0;
  char* end = nullptr;
  const double value = std::strtod(cell.c_str(), &end);
  if (end != cell.c_str() + cell.size() || errno == ERANGE) throw std::runtime_error(where + ": not a number: " + cell);
  if (!std::isfinite(value)) throw std::runtime_error(where + ": not finite");
  return value;
}

}  // namespace

cuae_proto::v1::Scene SceneFromCsvText(const std::string& text, const std::string& name) {
  cuae_proto::v1::Scene scene;
  std::istringstream in(text);
  std::string line;
  int line_no = 0;
  bool header = false;
  std::map<std::string, int> index;  // agent_id -> position in scene.agents
  while (std::getline(in, line)) {
    ++line_no;
    line = Trim(line);
    if (line.empty() || line[0] == '#') continue;
    auto cells = Split(line);
    for (auto& c : cells) c = Trim(c);
    if (!header) {
      if (cells != kColumns) {
        std::string want;
        for (const auto& c : kColumns) want += (want.empty() ? "" : ",") + c;
        throw std::runtime_error(name + ":" + std::to_string(line_no) + ": header must be " + want);
      }
      header = true;
      continue;
    }
    const std::string at = name + ":" + std::to_string(line_no);
    if (cells.size() != kColumns.size()) {
      throw std::runtime_error(at + ": " + std::to_string(cells.size()) + " columns, expected " +
                               std::to_string(kColumns.size()));
    }
    const std::string& id = cells[0];
    if (id.empty()) throw std::runtime_error(at + ": column agent_id: empty");
    auto found = index.find(id);
    cuae_proto::v1::Agent* agent = nullptr;
    if (found == index.end()) {
      index[id] = scene.agents_size();
      agent = scene.add_agents();
      agent->set_agent_id(id);
      agent->set_agent_type(cells[1]);
      agent->set_length_m(Number(cells[2], at + ": column length_m"));
      agent->set_width_m(Number(cells[3], at + ": column width_m"));
    } else {
      agent = scene.mutable_agents(found->second);
    }
    auto* state = agent->add_states();
    state->set_t_s(Number(cells[4], at + ": column t_s"));
    state->set_x_m(Number(cells[5], at + ": column x_m"));
    state->set_y_m(Number(cells[6], at + ": column y_m"));
    state->set_heading_rad(Number(cells[7], at + ": column heading_rad"));
    state->set_speed_mps(Number(cells[8], at + ": column speed_mps"));
  }
  if (!header) throw std::runtime_error(name + ": no header line");
  if (scene.agents_size() == 0) throw std::runtime_error(name + ": no agent rows");
  scene.mutable_header()->set_frame_id("map");
  return scene;
}

cuae_proto::v1::Scene SceneFromCsv(const std::string& path) { return SceneFromCsvText(ReadFile(path), path); }

}  // namespace cuae
