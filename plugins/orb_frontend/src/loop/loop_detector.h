// Loop candidate detection over the PlaceIndex (ORB-SLAM2 LoopClosing::DetectLoop, Mur-Artal et
// al. 2015 Sec. VII-A): a keyframe's candidates are the indexed keyframes outside its covisible
// neighbourhood whose tf-idf score beats the neighbourhood's own scores; candidates are grouped
// with their covisible keyframes (accumulated group score), and a group is accepted only when
// groups overlapping it were also candidates for `consistency` consecutive query keyframes.
//
// The map is seen through a small interface so the detector is tested alone. Thread safety: none
// (mapping thread, under the caller's map mutex).
#pragma once

#include <functional>
#include <set>
#include <string>
#include <vector>

#include "place_index.h"

namespace orbeez::orb::loop {

struct LoopDetectorOptions {
  // A candidate must score at least this fraction of the query's best covisible neighbour
  // (the normalized score; ORB-SLAM's "best covisible" normalization) and at least the weakest
  // covisible neighbour's score (ORB-SLAM2's minScore).
  double min_score_ratio = 0.5;
  double min_common_ratio = 0.8;   // of the best candidate's shared words (ORB-SLAM2)
  int min_common_words = 20;
  double group_score_ratio = 0.75; // groups accumulating this fraction of the best group's score
  int group_size = 10;             // covisible keyframes accumulated per candidate
  int consistency = 3;             // consecutive consistent detections before acceptance
  int min_keyframes = 10;          // no detection before this many keyframes are indexed
};

// The parts of the map the detector needs.
struct CovisibilityView {
  // The keyframe's covisible keyframes, strongest first (at most n; n < 0: all).
  std::function<std::vector<int>(int keyframe, int n)> best_covisible;
  // Keyframes that may not be candidates (e.g. retired by a monocular reset); empty: none.
  std::function<bool(int keyframe)> excluded;
};

struct LoopDetection {
  std::vector<PlaceCandidate> accepted;  // consistent candidates, best score first
  int raw_candidates = 0;                // candidates before the consistency check
  double reference_score = 0;            // best covisible neighbour's score
};

class LoopDetector {
 public:
  explicit LoopDetector(const LoopDetectorOptions& options = {}) : options_(options) {}

  // Candidates for `query_keyframe` (not yet added to the index) with histogram `bow`.
  LoopDetection detect(const PlaceIndex& index, int query_keyframe, const BowVector& bow, const CovisibilityView& view);

  // After a loop is closed ORB-SLAM2 restarts the consistency (the groups refer to the old map).
  void reset() { consistent_.clear(); }

 private:
  struct Group {
    std::set<int> members;
    int count = 0;
  };
  LoopDetectorOptions options_;
  std::vector<Group> consistent_;
};

}  // namespace orbeez::orb::loop
