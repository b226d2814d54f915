// The run report: one self-contained HTML page (report.html) in a run's output folder, built
// only from the files the run left there, so `orbeez run` and `orbeez eval RUN_DIR` produce the
// same page and an old run folder can be re-reported.
//
// Contents: the headline metrics table (every metrics.json key in a collapsible table below),
// the trajectory plot (trajectory.png: estimate vs ground truth, top and side views), the loss of
// every map over time (maps/<name>/loss.csv), PSNR over training time (maps/<name>/progress.csv,
// evaluation.progress_at_s), per-frame PSNR / Depth L1 of the evaluation renders
// (renders/<map>_frames.csv), the tracking timeline (frames.csv: state, tracked points, keyframes,
// dropped keyframes, time per frame) and a strip of rendered frames beside the real ones
// (renders/<map>_NNNNNN.png). Images are inlined as base64 data URIs (renders re-encoded as
// JPEG) and charts are inline SVG: the page needs no server, no network and no other file.
#pragma once

#include <string>

namespace orbeez {

// Writes <run_dir>/report.html atomically and returns its path. Files that are missing (a run
// without maps has no loss.csv, a dataset without ground truth no renders) leave their section
// out with a one-line note. Throws std::runtime_error when run_dir has no metrics.json or the
// page cannot be written.
std::string write_run_report(const std::string& run_dir);

}  // namespace orbeez
