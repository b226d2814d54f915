#include "pose_graph.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <cmath>

namespace orbeez::orb::loop {
namespace {

// Parameter blocks per node: quaternion (w, x, y, z; Ceres order), translation, log-scale.
struct NodeBlocks {
  double q[4];
  double t[3];
  double log_s[1];
};

// e = log(S_ij^-1 * S_i * S_j^-1), approximated by (2 vec(q_e), t_e, log s_e): exact at the
// optimum and a smooth, well-conditioned residual around it (the same first-order error g2o's
// Sim3 edge linearizes).
struct Sim3EdgeCost {
  explicit Sim3EdgeCost(const Sim3& measured, double weight) : m_inv_(measured.inverse()), w_(weight) {}
  template <typename T>
  bool operator()(const T* qi, const T* ti, const T* li, const T* qj, const T* tj, const T* lj, T* r) const {
    // S_j^-1 = (R_j^T, -R_j^T t_j / s_j, 1 / s_j).
    const T sj = ceres::exp(lj[0]), si = ceres::exp(li[0]);
    const T qj_inv[4] = {qj[0], -qj[1], -qj[2], -qj[3]};
    T tj_rot[3];
    ceres::UnitQuaternionRotatePoint(qj_inv, tj, tj_rot);
    const T tj_inv[3] = {-tj_rot[0] / sj, -tj_rot[1] / sj, -tj_rot[2] / sj};
    // A = S_i * S_j^-1.
    T qa[4];
    ceres::QuaternionProduct(qi, qj_inv, qa);
    T ta_rot[3];
    ceres::UnitQuaternionRotatePoint(qi, tj_inv, ta_rot);
    const T ta[3] = {si * ta_rot[0] + ti[0], si * ta_rot[1] + ti[1], si * ta_rot[2] + ti[2]};
    const T la = li[0] - lj[0];
    // E = M^-1 * A.
    const T qm[4] = {T(m_inv_.q.w()), T(m_inv_.q.x()), T(m_inv_.q.y()), T(m_inv_.q.z())};
    T qe[4];
    ceres::QuaternionProduct(qm, qa, qe);
    T te_rot[3];
    ceres::UnitQuaternionRotatePoint(qm, ta, te_rot);
    const T sm = T(m_inv_.s);
    const T te[3] = {sm * te_rot[0] + T(m_inv_.t.x()), sm * te_rot[1] + T(m_inv_.t.y()),
                     sm * te_rot[2] + T(m_inv_.t.z())};
    // Shortest rotation: q and -q are the same rotation.
    const T sign = qe[0] < T(0) ? T(-1) : T(1);
    const T w = T(w_);
    r[0] = w * T(2) * sign * qe[1];
    r[1] = w * T(2) * sign * qe[2];
    r[2] = w * T(2) * sign * qe[3];
    r[3] = w * te[0];
    r[4] = w * te[1];
    r[5] = w * te[2];
    r[6] = w * (la + T(std::log(m_inv_.s)));
    return true;
  }
  Sim3 m_inv_;
  double w_;
};

// Aborts the solve when the caller's stop predicate turns true (shutdown).
class StopCallback final : public ceres::IterationCallback {
 public:
  explicit StopCallback(const std::function<bool()>& stop) : stop_(stop) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary&) override {
    if (!stop_()) return ceres::SOLVER_CONTINUE;
    stopped = true;
    return ceres::SOLVER_ABORT;
  }
  bool stopped = false;

 private:
  const std::function<bool()>& stop_;
};

}  // namespace

PoseGraphResult optimize_pose_graph(std::vector<PoseGraphNode>& nodes, const std::vector<PoseGraphEdge>& edges,
                                    const PoseGraphOptions& options) {
  PoseGraphResult result;
  if (nodes.empty() || edges.empty()) {
    result.failure = "empty pose graph";
    return result;
  }
  std::vector<NodeBlocks> blocks(nodes.size());
  for (std::size_t k = 0; k < nodes.size(); ++k) {
    const Sim3& S = nodes[k].S_cw;
    if (!(S.s > 0) || !S.t.allFinite() || !S.q.coeffs().allFinite()) {
      result.failure = "non-finite initial node " + std::to_string(k);
      return result;
    }
    blocks[k] = {{S.q.w(), S.q.x(), S.q.y(), S.q.z()}, {S.t.x(), S.t.y(), S.t.z()}, {std::log(S.s)}};
  }
  ceres::Problem problem;
  std::vector<char> used(nodes.size(), 0);
  for (const PoseGraphEdge& e : edges) {
    if (e.i < 0 || e.j < 0 || e.i >= static_cast<int>(nodes.size()) || e.j >= static_cast<int>(nodes.size()) || e.i == e.j) {
      result.failure = "edge with invalid nodes";
      return result;
    }
    NodeBlocks& a = blocks[static_cast<std::size_t>(e.i)];
    NodeBlocks& b = blocks[static_cast<std::size_t>(e.j)];
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<Sim3EdgeCost, 7, 4, 3, 1, 4, 3, 1>(new Sim3EdgeCost(e.S_ij, e.weight)),
                             nullptr, a.q, a.t, a.log_s, b.q, b.t, b.log_s);
    used[static_cast<std::size_t>(e.i)] = used[static_cast<std::size_t>(e.j)] = 1;
  }
  bool any_fixed = false;
  for (std::size_t k = 0; k < nodes.size(); ++k) {
    if (!used[k]) continue;
    NodeBlocks& b = blocks[k];
    problem.SetManifold(b.q, new ceres::QuaternionManifold());
    if (nodes[k].fixed) {
      problem.SetParameterBlockConstant(b.q);
      problem.SetParameterBlockConstant(b.t);
      any_fixed = true;
    }
    if (nodes[k].fixed || options.fix_scale) problem.SetParameterBlockConstant(b.log_s);
  }
  if (!any_fixed) {
    result.failure = "no fixed node (the gauge is free)";
    return result;
  }
  ceres::Solver::Options o;
  o.max_num_iterations = options.iterations;
  o.max_solver_time_in_seconds = options.max_seconds;
  o.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
  o.num_threads = options.threads;
  StopCallback stop(options.stop);
  if (options.stop) o.callbacks.push_back(&stop);
  ceres::Solver::Summary summary;
  ceres::Solve(o, &problem, &summary);
  if (stop.stopped) {
    result.cancelled = true;
    result.failure = "cancelled (stop requested)";
    return result;
  }
  result.initial_cost = summary.initial_cost;
  result.final_cost = summary.final_cost;
  result.iterations = static_cast<int>(summary.iterations.size());
  if (!summary.IsSolutionUsable() || !std::isfinite(summary.final_cost)) {
    result.failure = "Ceres: " + summary.message;
    return result;
  }
  if (summary.final_cost > summary.initial_cost) {
    result.failure = "cost rose from " + std::to_string(summary.initial_cost) + " to " + std::to_string(summary.final_cost);
    return result;
  }
  for (std::size_t k = 0; k < nodes.size(); ++k) {
    const NodeBlocks& b = blocks[k];
    const Sim3 S(Eigen::Quaterniond(b.q[0], b.q[1], b.q[2], b.q[3]), Eigen::Vector3d(b.t[0], b.t[1], b.t[2]),
                 std::exp(b.log_s[0]));
    if (!S.t.allFinite() || !(S.s > 0)) {
      result.failure = "non-finite optimized node";
      return result;
    }
  }
  for (std::size_t k = 0; k < nodes.size(); ++k) {
    const NodeBlocks& b = blocks[k];
    nodes[k].S_cw = Sim3(Eigen::Quaterniond(b.q[0], b.q[1], b.q[2], b.q[3]), Eigen::Vector3d(b.t[0], b.t[1], b.t[2]),
                         std::exp(b.log_s[0]));
  }
  result.converged = true;
  return result;
}

}  // namespace orbeez::orb::loop
