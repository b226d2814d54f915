// Flat JSON records of trajectory metrics, as written to metrics.json by runs and benchmarks.
//
// Keys (all lengths in metres, angles in radians, times in seconds; a statistic that could not be
// computed, e.g. RPE with no frame pair delta apart, is NaN and is written as JSON null):
//   ate_rmse_m       ATE translation RMSE after alignment
//   ate_mean_m       ATE mean
//   ate_median_m     ATE median
//   ate_max_m        ATE maximum
//   ate_std_m        ATE standard deviation (population)
//   ate_matched      number of estimate poses associated with ground truth and used
//   ate_alignment    "se3", "sim3" or "none": how the estimate was aligned before measuring
//   ate_scale        scale of the alignment (1 for "se3" and "none")
//   rpe_trans_rmse_m RPE translation RMSE over frame pairs rpe_delta_s apart
//   rpe_rot_rmse_rad RPE rotation RMSE over the same pairs
//   rpe_delta_s      the RPE frame spacing
//   rpe_rot_ratio    median over those pairs of angle(estimated relative rotation) / angle(ground
//                    truth's), pairs with a ground-truth rotation > 1 degree (1 = right; < 1:
//                    the estimate under-rotates, e.g. a too-long focal length)
//   rpe_trans_ratio  the same for relative translation norms (> 1 cm), after the Sim3 scale
//   rpe_rot_ratio_x, _y, _z  per camera axis (tilt, pan, roll): slope of the estimate's relative
//                    rotation vector component on the ground truth's over those pairs (a focal
//                    error shrinks x and y, not z); null for an axis the truth never turns about
//   rpe_rot_ratio_pairs, rpe_trans_ratio_pairs  how many pairs each ratio used
#pragma once

#include <string>

#include <nlohmann/json.hpp>

#include "orbeez/framework/evaluation.h"

namespace orbeez {

// "none", "se3", "sim3".
std::string alignment_name(Alignment alignment);
// Inverse of alignment_name (case-sensitive); throws std::invalid_argument listing the choices.
Alignment parse_alignment(const std::string& name);

// ate_* keys above. `alignment` is the mode compute_ate was called with (AteResult does not keep it).
nlohmann::json ate_to_json(const AteResult& ate, Alignment alignment);
// rpe_* keys above.
nlohmann::json rpe_to_json(const RpeResult& rpe);
// Adds every key of `extra` to `target` (overwriting equal keys); both must be objects.
void merge_json(nlohmann::json& target, const nlohmann::json& extra);

// Writes `object` (pretty-printed, `indent` spaces, trailing newline) atomically to `path`.
// Throws std::runtime_error naming the path on failure.
void write_json_atomic(const std::string& path, const nlohmann::json& object, int indent = 2);

}  // namespace orbeez
