#include "orbeez/framework/metrics_json.h"

#include <stdexcept>

#include "orbeez/framework/io.h"

namespace orbeez {

std::string alignment_name(Alignment alignment) {
  switch (alignment) {
    case Alignment::none:
      return "none";
    case Alignment::se3:
      return "se3";
    case Alignment::sim3:
      return "sim3";
  }
  return "none";
}

Alignment parse_alignment(const std::string& name) {
  if (name == "none") return Alignment::none;
  if (name == "se3") return Alignment::se3;
  if (name == "sim3") return Alignment::sim3;
  throw std::invalid_argument("unknown trajectory alignment '" + name + "'; choose one of: none, se3, sim3");
}

nlohmann::json ate_to_json(const AteResult& ate, Alignment alignment) {
  // nlohmann::json stores NaN as a number and dumps it as null, which is what the schema wants.
  return nlohmann::json{
      {"ate_rmse_m", ate.translation.rmse},
      {"ate_mean_m", ate.translation.mean},
      {"ate_median_m", ate.translation.median},
      {"ate_max_m", ate.translation.max},
      {"ate_std_m", ate.translation.std},
      {"ate_matched", ate.matched},
      {"ate_alignment", alignment_name(alignment)},
      {"ate_scale", ate.alignment.scale},
  };
}

nlohmann::json rpe_to_json(const RpeResult& rpe) {
  return nlohmann::json{
      {"rpe_trans_rmse_m", rpe.translation.rmse},
      {"rpe_rot_rmse_rad", rpe.rotation.rmse},
      {"rpe_delta_s", rpe.delta_s},
      {"rpe_rot_ratio", rpe.rotation_ratio},
      {"rpe_rot_ratio_x", rpe.rotation_axis_ratio.x()},
      {"rpe_rot_ratio_y", rpe.rotation_axis_ratio.y()},
      {"rpe_rot_ratio_z", rpe.rotation_axis_ratio.z()},
      {"rpe_trans_ratio", rpe.translation_ratio},
      {"rpe_rot_ratio_pairs", rpe.rotation_ratio_pairs},
      {"rpe_trans_ratio_pairs", rpe.translation_ratio_pairs},
  };
}

void merge_json(nlohmann::json& target, const nlohmann::json& extra) {
  if (target.is_null()) target = nlohmann::json::object();
  if (!target.is_object() || !extra.is_object()) {
    throw std::invalid_argument("merge_json: both values must be JSON objects");
  }
  for (auto it = extra.begin(); it != extra.end(); ++it) target[it.key()] = it.value();
}

void write_json_atomic(const std::string& path, const nlohmann::json& object, int indent) {
  const std::string text = object.dump(indent) + "\n";
  write_text_atomic(path, text);
}

}  // namespace orbeez
