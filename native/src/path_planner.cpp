// Planning a parameter set's joint plan outside the control cycle: IK along the Cartesian
// path (each sample seeded by extrapolating the two before it), the clamped cubic spline
// through the samples, the whole-horizon safety preview (NaN/Inf, joint window, velocity, workspace by FK) and the
// quintic playback coefficients. The same numbers as coachd.daemon.planner's Python
// generator (the reference; tests hold them together), done in C++.
//
// Python fills the plan's task columns (the primitive's roll-out) and the samples a
// correction keeps, then either
//   * run(until_ns): does the work in the calling thread until done or until the clock
//     reaches until_ns (the loop's slack, resumed in the next cycle's), or
//   * launch(): hands the job to the planner's own thread, which computes it without the
//     GIL (it never touches a Python object) while the loop runs on; poll() tells when it
//     is done. The loop never waits for it: launch, poll and cancel only flip atomics.
// The plan arrays are the caller's (a plan the loop does not play while it is built).
#include "common.hpp"

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/spatial.hpp>  // log3

#include <pthread.h>
#include <sched.h>

#include <atomic>
#include <condition_variable>
#include <mutex>
#include <thread>
#include <vector>

namespace coachd {
namespace {

enum State : int { IDLE = 0, RUNNING = 1, DONE = 2, REFUSED = 3, CANCELLED = 4 };
enum Stage : int { SEED = 0, SAMPLES = 1, SPLINE = 2, PREVIEW = 3, FINISH = 4 };
// report slots (doubles): what the preview found, and how much work the job was
enum Report : int {
    R_NOT_FINITE = 0,            // 1: the joint path holds a NaN or an Inf
    R_WINDOW_I = 1, R_WINDOW_J = 2, R_WINDOW_Q = 3,  // first sample, joint outside the window
    R_SPEED_I = 4, R_SPEED_J = 5, R_SPEED = 6,       // first sample, joint over its speed
    R_TOOL_I = 7, R_TOOL_X = 8, R_TOOL_Y = 9, R_TOOL_Z = 10,  // first tool point outside
    R_IK_STEPS = 11,             // DLS steps taken
    R_SAMPLES = 12,              // samples solved (IK) or evaluated (FK)
    R_NS_SAMPLES = 13, R_NS_SPLINE = 14, R_NS_PREVIEW = 15,  // ns spent in each stage
    R_THREAD_START = 16, R_THREAD_END = 17,  // steady clock (ns) the thread took / ended the job
    REPORT_SIZE = 18
};

}  // namespace

class PathPlanner {
  public:
    PathPlanner(Ints joint_types, ConstMat joint_axes, ConstArr3 joint_placements,
                Ints joint_parents, int64_t frame_joint, ConstMat frame_placement, Ints task_axes,
                Vec lower, Vec upper, ConstMat orientation, double orientation_weight,
                double damping, double tol, int64_t seed_iterations, int64_t sample_steps,
                double max_step, Vec times, Vec q_min, Vec q_max, Vec v_max, Vec workspace_min,
                Vec workspace_max, Vec report)
        : nj_(lower.shape(0)),
          report_(report) {
        model_ = chain_model(joint_types, joint_axes, joint_placements, joint_parents,
                             frame_joint, frame_placement, nj_);
        data_ = pinocchio::Data(model_);
        fid_ = model_.getFrameId("tool");
        for (auto* a : {&upper, &q_min, &q_max, &v_max}) check_len(*a, nj_, "joint vector");
        if (workspace_min.shape(0) != 3 || workspace_max.shape(0) != 3)
            throw std::invalid_argument("workspace: 3 values");
        if (report.shape(0) != REPORT_SIZE) throw std::invalid_argument("report: 18 values");
        auto copy = [](const Vec& a) { return std::vector<double>(a.data(), a.data() + a.shape(0)); };
        lower_ = copy(lower), upper_ = copy(upper), q_min_ = copy(q_min), q_max_ = copy(q_max);
        v_max_ = copy(v_max), times_ = copy(times);
        for (int k = 0; k < 3; ++k) ws_lo_[k] = workspace_min.data()[k], ws_hi_[k] = workspace_max.data()[k];
        for (size_t k = 0; k < task_axes.shape(0); ++k) {
            const int64_t a = task_axes.data()[k];
            if (a < 0 || a > 2) throw std::invalid_argument("task axes must be 0, 1 or 2");
            axes_.push_back(static_cast<int>(a));
        }
        nt_ = axes_.size();
        has_orientation_ = orientation.shape(0) == 3;
        if (has_orientation_) {
            if (orientation.shape(1) != 3) throw std::invalid_argument("orientation: (3, 3)");
            for (int r = 0; r < 3; ++r)
                for (int c = 0; c < 3; ++c) held_(r, c) = orientation(r, c);
        }
        w_ = orientation_weight, lam2_ = damping * damping, tol_ = tol;
        seed_iterations_ = seed_iterations, sample_steps_ = sample_steps, max_step_ = max_step;
        rows_ = nt_ + (has_orientation_ ? 3 : 0);
        n_ = times_.size();
        q_ = Eigen::VectorXd::Zero(nj_);
        e_ = Eigen::VectorXd::Zero(rows_);
        j_ = Eigen::MatrixXd::Zero(rows_, nj_);
        jac_ = pinocchio::Data::Matrix6x::Zero(6, nj_);
        a_ = Eigen::MatrixXd::Zero(rows_, rows_);
        dq_ = Eigen::VectorXd::Zero(nj_);
        lu_ = Eigen::PartialPivLU<Eigen::MatrixXd>(rows_);
        start_.assign(nj_, 0.0);
        tool_.assign(3 * n_, 0.0);
        rhs_.assign(n_ * 1, 0.0);
        cprime_.assign(n_ > 0 ? n_ : 1, 0.0);
        double c = 0.25;  // the Thomas algorithm's c' for diagonal 4, off-diagonals 1
        for (size_t k = 0; k < n_; ++k) cprime_[k] = c, c = 1.0 / (4.0 - c);
        worker_ = std::thread([this] { serve(); });
    }

    ~PathPlanner() {
        cancel_.store(true);
        {
            std::lock_guard<std::mutex> lk(mu_);
            quit_ = true;
        }
        cv_.notify_one();
        worker_.join();
    }

    PathPlanner(const PathPlanner&) = delete;
    PathPlanner& operator=(const PathPlanner&) = delete;

    // A new job over a plan's arrays (from Python, while no job runs).
    void begin(Mat pos, Mat vel, Mat acc, Arr3 coef, Vec seed, ConstVec start, int64_t first,
               bool cartesian, bool preview) {
        if (in_thread_.load(std::memory_order_acquire))
            throw std::runtime_error("the planner's thread still has a job");
        const size_t width = nj_ + nt_;
        if (pos.shape(0) != n_ || pos.shape(1) != width || vel.shape(0) != n_ ||
            vel.shape(1) != width || acc.shape(0) != n_ || acc.shape(1) != width ||
            coef.shape(0) != (n_ > 1 ? n_ - 1 : 1) || coef.shape(1) != 6 || coef.shape(2) != width)
            throw std::invalid_argument("plan arrays do not match the planner");
        check_len(seed, nj_, "seed");
        check_len(start, nj_, "start");
        if (first < 0 || static_cast<size_t>(first) >= n_) throw std::invalid_argument("first");
        pos_owner_ = pos, vel_owner_ = vel, acc_owner_ = acc, coef_owner_ = coef, seed_owner_ = seed;
        pos_ = pos.data(), vel_ = vel.data(), acc_ = acc.data(), coef_ = coef.data();
        seed_ = seed.data();
        for (size_t k = 0; k < nj_; ++k) start_[k] = start.data()[k];
        width_ = width;
        first_ = static_cast<size_t>(first);
        cartesian_ = cartesian, preview_ = preview;
        stage_ = SEED;
        next_ = 0;
        double* r = report_.data();
        for (int k = 0; k < REPORT_SIZE; ++k) r[k] = 0.0;
        r[R_WINDOW_I] = r[R_SPEED_I] = r[R_TOOL_I] = -1.0;
        cancel_.store(false);
        state_.store(IDLE, std::memory_order_release);
    }

    // Work in this thread until done or the clock reaches until_ns (<= 0: to the end).
    int run(int64_t until_ns) {
        if (in_thread_.load(std::memory_order_acquire))
            throw std::runtime_error("the planner's thread has this job");
        const int s = work(until_ns);
        state_.store(s, std::memory_order_release);
        return s;
    }

    // Hand the job to the planner's thread; returns at once.
    void launch() {
        if (in_thread_.load(std::memory_order_acquire))
            throw std::runtime_error("the planner's thread still has a job");
        {
            std::lock_guard<std::mutex> lk(mu_);  // held only to hand over (never while working)
            pending_ = true;
            state_.store(RUNNING, std::memory_order_release);
            in_thread_.store(true, std::memory_order_release);
        }
        cv_.notify_one();
    }

    int poll() const { return state_.load(std::memory_order_acquire); }

    // the planner's thread has a job (launched, not finished or cancelled yet)
    bool busy() const { return in_thread_.load(std::memory_order_acquire); }

    void cancel() { cancel_.store(true); }

    // Scheduling of the planner's thread: 0 = SCHED_OTHER, else SCHED_FIFO at that priority
    // (below the loop's, so it never preempts the loop, and runs ahead of best-effort work).
    // Applied when the thread takes its next job; returns at once.
    void set_priority(int priority) { priority_.store(priority); }

    // the last job's thread scheduling: 0 SCHED_OTHER, >0 the FIFO priority, <0 not permitted
    int applied_priority() const { return applied_.load(); }

  private:
    void serve() {
        int current = 0;
        for (;;) {
            {
                std::unique_lock<std::mutex> lk(mu_);
                cv_.wait(lk, [this] { return pending_ || quit_; });
                if (quit_) return;
                pending_ = false;
            }
            const int want = priority_.load();
            if (want != current) {
                sched_param sp{};
                sp.sched_priority = want;
                const int rc = pthread_setschedparam(pthread_self(), want > 0 ? SCHED_FIFO : SCHED_OTHER, &sp);
                applied_.store(rc == 0 ? want : -1);
                current = want;  // not retried: a refusal stays a refusal
            }
            report_.data()[R_THREAD_START] = static_cast<double>(now_ns());
            const int s = work(0);
            report_.data()[R_THREAD_END] = static_cast<double>(now_ns());
            state_.store(s, std::memory_order_release);
            in_thread_.store(false, std::memory_order_release);
        }
    }

    // the job as a resumable sequence: the samples' IK (or FK), the spline, the preview's FK
    int work(int64_t until_ns) {
        mark_ = now_ns();
        const int s = work_slice(until_ns);
        charge();  // the rest of the slice, to the stage it ended in
        return s;
    }

    // the time since the last mark to the current stage's slot (its slices add up)
    void charge() {
        const int64_t now = now_ns();
        const int slot = stage_ <= SAMPLES ? R_NS_SAMPLES : stage_ == SPLINE ? R_NS_SPLINE : R_NS_PREVIEW;
        report_.data()[slot] += static_cast<double>(now - mark_);
        mark_ = now;
    }

    int work_slice(int64_t until_ns) {
        auto out_of_time = [until_ns] { return until_ns > 0 && now_ns() >= until_ns; };
        if (stage_ == SEED) {
            if (cartesian_) {
                if (first_ == 0) {
                    for (size_t k = 0; k < nj_; ++k)
                        q_[k] = np_max(np_min(start_[k], upper_[k]), lower_[k]);
                    solve(pos_ + nj_, seed_iterations_, true);
                    write_joints(0);
                    next_ = 1;
                } else {
                    for (size_t k = 0; k < nj_; ++k) q_[k] = pos_[(first_ - 1) * width_ + k];
                    next_ = first_;
                }
            } else {
                next_ = first_;
            }
            stage_ = SAMPLES;
        }
        if (stage_ == SAMPLES) {
            while (next_ < n_) {
                if (cancel_.load(std::memory_order_relaxed)) return CANCELLED;
                if (out_of_time()) return RUNNING;
                const size_t i = next_;
                if (cartesian_) {
                    if (i >= 2) extrapolate(i);
                    solve(pos_ + i * width_ + nj_, sample_steps_, false);
                    write_joints(i);
                } else {
                    for (size_t k = 0; k < nj_; ++k) q_[k] = pos_[i * width_ + k];
                    fk();
                    const auto& p = data_.oMf[fid_].translation();
                    for (size_t c = 0; c < nt_; ++c) pos_[i * width_ + nj_ + c] = p[axes_[c]];
                }
                report_.data()[R_SAMPLES] += 1.0;
                ++next_;
            }
            charge();
            stage_ = SPLINE;
        }
        if (stage_ == SPLINE) {
            if (out_of_time()) return RUNNING;
            if (first_ == 0)
                for (size_t c = 0; c < width_; ++c) vel_[c] = 0.0;  // the spline starts at rest
            spline(first_ > 0 ? first_ - 1 : 0);
            if (first_ == 0)
                for (size_t c = 0; c < width_; ++c) vel_[c] = 0.0, acc_[c] = 0.0;
            for (size_t c = 0; c < width_; ++c)  // and comes to rest on its last sample
                vel_[(n_ - 1) * width_ + c] = 0.0, acc_[(n_ - 1) * width_ + c] = 0.0;
            charge();
            stage_ = preview_ ? PREVIEW : FINISH;
            next_ = 0;
            if (preview_ && !check_path()) return REFUSED;
        }
        if (stage_ == PREVIEW) {
            while (next_ < n_) {
                if (cancel_.load(std::memory_order_relaxed)) return CANCELLED;
                if (out_of_time()) return RUNNING;
                for (size_t k = 0; k < nj_; ++k) q_[k] = pos_[next_ * width_ + k];
                pinocchio::forwardKinematics(model_, data_, q_);
                pinocchio::updateFramePlacement(model_, data_, fid_);
                const auto& p = data_.oMf[fid_].translation();
                for (int c = 0; c < 3; ++c) tool_[3 * next_ + c] = p[c];
                ++next_;
            }
            stage_ = FINISH;
            if (!check_workspace()) return REFUSED;
        }
        fit();
        return DONE;
    }

    // the seed of sample i: the line through the two samples before it (a smooth path moves
    // on about as it did: one DLS step then usually suffices, against two from the last one)
    void extrapolate(size_t i) {
        const double* p1 = pos_ + (i - 1) * width_;
        const double* p2 = pos_ + (i - 2) * width_;
        for (size_t k = 0; k < nj_; ++k)
            q_[k] = np_max(np_min(2.0 * p1[k] - p2[k], upper_[k]), lower_[k]);
    }

    void write_joints(size_t i) {
        for (size_t k = 0; k < nj_; ++k) pos_[i * width_ + k] = q_[k], seed_[k] = q_[k];
    }

    void fk() {  // Kinematics.fk: all frames' placements at q_
        pinocchio::forwardKinematics(model_, data_, q_);
        pinocchio::updateFramePlacement(model_, data_, fid_);
    }

    // -- IK (coachd.robots.kinematics.Kinematics.ik / ik_step_into) -------------------
    // the residual at q_ (and with jacobian, its Jacobian); returns the residual's norm.
    // Without the Jacobian only the forward kinematics run: the same placements, so the
    // same residual, for the check after a step that usually ends the sample.
    double residual(const double* target, bool jacobian) {
        if (jacobian)
            pinocchio::computeJointJacobians(model_, data_, q_);
        else
            pinocchio::forwardKinematics(model_, data_, q_);
        pinocchio::updateFramePlacement(model_, data_, fid_);
        const pinocchio::SE3& oMf = data_.oMf[fid_];
        if (jacobian)
            pinocchio::getFrameJacobian(model_, data_, fid_, pinocchio::LOCAL_WORLD_ALIGNED, jac_);
        for (size_t r = 0; r < nt_; ++r) {
            e_[r] = target[r] - oMf.translation()[axes_[r]];
            if (jacobian) j_.row(r) = jac_.row(axes_[r]);
        }
        if (has_orientation_) {
            const Eigen::Matrix3d rot = held_ * oMf.rotation().transpose();
            const Eigen::Vector3d lg = pinocchio::log3(rot);
            for (int r = 0; r < 3; ++r) {
                e_[nt_ + r] = w_ * lg[r];
                if (jacobian) j_.row(nt_ + r) = jac_.row(3 + r) * w_;
            }
        }
        return std::sqrt(e_.dot(e_));
    }

    // Damped-least-squares steps toward target from q_ (at most max_steps; stops on tol).
    // seed: Kinematics.ik (a linear solve of any size); else ik_step_into's small solver.
    void solve(const double* target, int64_t max_steps, bool seed) {
        double* rep = report_.data();
        double err = residual(target, true);
        bool have_jacobian = true;
        for (int64_t it = 0;; ++it) {
            if (err < tol_ || it == max_steps) break;
            if (!have_jacobian) residual(target, true);  // at the same q_: the same residual
            a_.noalias() = j_ * j_.transpose();
            for (size_t d = 0; d < rows_; ++d) a_(d, d) += lam2_;
            solve_small(seed);
            dq_.noalias() = j_.transpose() * x_;
            double biggest = 0.0;
            for (size_t k = 0; k < nj_; ++k) biggest = np_max(biggest, std::fabs(dq_[k]));
            if (biggest > max_step_) dq_ *= max_step_ / biggest;
            for (size_t k = 0; k < nj_; ++k)
                q_[k] = np_max(np_min(q_[k] + dq_[k], upper_[k]), lower_[k]);
            rep[R_IK_STEPS] += 1.0;
            err = residual(target, false);
            have_jacobian = false;
        }
    }

    // x_ = a_⁻¹ e_: Cramer's rule for 2 and 3 rows (kinematics._solve_small), else LU
    void solve_small(bool seed) {
        x_.resize(rows_);
        const Eigen::MatrixXd& a = a_;
        const Eigen::VectorXd& b = e_;
        if (!seed && rows_ == 3) {
            const double c00 = a(1, 1) * a(2, 2) - a(1, 2) * a(2, 1);
            const double c01 = a(1, 2) * a(2, 0) - a(1, 0) * a(2, 2);
            const double c02 = a(1, 0) * a(2, 1) - a(1, 1) * a(2, 0);
            const double det = a(0, 0) * c00 + a(0, 1) * c01 + a(0, 2) * c02;
            x_[0] = (b[0] * c00 + a(0, 1) * (a(1, 2) * b[2] - b[1] * a(2, 2)) +
                     a(0, 2) * (b[1] * a(2, 1) - a(1, 1) * b[2])) / det;
            x_[1] = (a(0, 0) * (b[1] * a(2, 2) - a(1, 2) * b[2]) + b[0] * c01 +
                     a(0, 2) * (a(1, 0) * b[2] - b[1] * a(2, 0))) / det;
            x_[2] = (a(0, 0) * (a(1, 1) * b[2] - b[1] * a(2, 1)) +
                     a(0, 1) * (b[1] * a(2, 0) - a(1, 0) * b[2]) + b[0] * c02) / det;
        } else if (!seed && rows_ == 2) {
            const double det = a(0, 0) * a(1, 1) - a(0, 1) * a(1, 0);
            x_[0] = (b[0] * a(1, 1) - a(0, 1) * b[1]) / det;
            x_[1] = (a(0, 0) * b[1] - a(1, 0) * b[0]) / det;
        } else {
            lu_.compute(a_);
            x_.noalias() = lu_.solve(b);
        }
    }

    // -- the clamped cubic spline through the samples (Planner._spline) ----------------
    void spline(size_t f) {
        const size_t n = n_, w = width_;
        if (n < f + 2) return;
        const double h = dt();
        const double k3 = 3.0 / h;
        double* p = pos_;
        double* m = vel_;
        double* a = acc_;
        rhs_.resize(n * w);
        for (size_t c = 0; c < w; ++c) m[(n - 1) * w + c] = 0.0;
        const size_t last = n - 2;
        for (size_t i = f + 1, r = 0; i <= last; ++i, ++r) {
            double* d = rhs_.data() + i * w;
            for (size_t c = 0; c < w; ++c) {
                double v = (p[(i + 1) * w + c] - p[(i - 1) * w + c]) * k3;
                v -= r == 0 ? m[f * w + c] : rhs_[(i - 1) * w + c];
                if (i == last) v -= m[(n - 1) * w + c];
                d[c] = v * cprime_[r];
            }
        }
        if (last > f) {
            for (size_t c = 0; c < w; ++c) m[last * w + c] = rhs_[last * w + c];
            for (size_t i = last - 1, r = last - f - 2 + 1; i > f; --i) {
                --r;  // r runs last−f−2 … 0 as i runs last−1 … f+1
                for (size_t c = 0; c < w; ++c)
                    m[i * w + c] = rhs_[i * w + c] - m[(i + 1) * w + c] * cprime_[r];
            }
        }
        const double h2 = h * h;
        for (size_t i = f; i + 1 < n; ++i) {
            for (size_t c = 0; c < w; ++c) {
                const double d = (p[(i + 1) * w + c] - p[i * w + c]) / h2;
                a[i * w + c] = 6.0 * d - (4.0 * m[i * w + c] + 2.0 * m[(i + 1) * w + c]) / h;
            }
        }
        for (size_t c = 0; c < w; ++c) {
            const double d = (p[(n - 1) * w + c] - p[(n - 2) * w + c]) / h2;
            a[(n - 1) * w + c] = -6.0 * d + (2.0 * m[(n - 2) * w + c] + 4.0 * m[(n - 1) * w + c]) / h;
        }
    }

    double dt() const { return n_ > 1 ? times_[1] - times_[0] : 1.0; }

    // -- the preview (coachd.safety.preview.preview_steps) -------------------------------
    // NaN/Inf, joint window and velocity over the joint path; false if it is refused
    bool check_path() {
        double* rep = report_.data();
        const size_t n = n_, w = width_;
        for (size_t i = 0; i < n; ++i)
            for (size_t k = 0; k < nj_; ++k)
                if (!std::isfinite(pos_[i * w + k])) {
                    rep[R_NOT_FINITE] = 1.0;
                    return false;
                }
        bool refused = false;
        for (size_t i = 0; i < n && !refused; ++i)
            for (size_t k = 0; k < nj_; ++k) {
                const double q = pos_[i * w + k];
                if (q < q_min_[k] || q > q_max_[k]) {
                    rep[R_WINDOW_I] = i, rep[R_WINDOW_J] = k, rep[R_WINDOW_Q] = q;
                    refused = true;
                    break;
                }
            }
        bool fast = false;
        for (size_t i = 0; i + 1 < n && !fast; ++i) {
            const double step = times_[i + 1] - times_[i];
            for (size_t k = 0; k < nj_; ++k) {
                const double speed = std::fabs(pos_[(i + 1) * w + k] - pos_[i * w + k]) / step;
                if (speed > v_max_[k]) {
                    rep[R_SPEED_I] = i, rep[R_SPEED_J] = k, rep[R_SPEED] = speed;
                    fast = true;
                    break;
                }
            }
        }
        found_ = refused || fast;
        return true;  // the workspace is checked after the FK; refused then with all findings
    }

    bool check_workspace() {
        double* rep = report_.data();
        for (size_t i = 0; i < n_; ++i) {
            const double* x = tool_.data() + 3 * i;
            bool out = false;
            for (int c = 0; c < 3; ++c) out = out || x[c] < ws_lo_[c] || x[c] > ws_hi_[c];
            if (out) {
                rep[R_TOOL_I] = i, rep[R_TOOL_X] = x[0], rep[R_TOOL_Y] = x[1], rep[R_TOOL_Z] = x[2];
                return false;
            }
        }
        return !found_;
    }

    // -- playback coefficients (Plan.fit) -----------------------------------------------
    void fit() {
        const size_t w = width_;
        double* c = coef_;
        if (n_ < 2) {
            for (size_t k = 0; k < w; ++k) c[k] = pos_[k];
            return;
        }
        const double h = dt(), hh = h * h;
        for (size_t i = 0; i + 1 < n_; ++i) {
            double* ci = c + i * 6 * w;
            for (size_t k = 0; k < w; ++k) {
                const double p0 = pos_[i * w + k], p1 = pos_[(i + 1) * w + k];
                const double v0 = vel_[i * w + k] * h, v1 = vel_[(i + 1) * w + k] * h;
                const double a0 = acc_[i * w + k] * hh, a1 = acc_[(i + 1) * w + k] * hh;
                ci[k] = p0;
                ci[w + k] = v0;
                ci[2 * w + k] = 0.5 * a0;
                ci[3 * w + k] = -10 * p0 - 6 * v0 - 1.5 * a0 + 10 * p1 - 4 * v1 + 0.5 * a1;
                ci[4 * w + k] = 15 * p0 + 8 * v0 + 1.5 * a0 - 15 * p1 + 7 * v1 - a1;
                ci[5 * w + k] = -6 * p0 - 3 * v0 - 0.5 * a0 + 6 * p1 - 3 * v1 + 0.5 * a1;
            }
        }
    }

    size_t nj_, nt_ = 0, n_ = 0, rows_ = 0, width_ = 0, first_ = 0, next_ = 0;
    Vec report_;
    pinocchio::Model model_;
    pinocchio::Data data_;
    pinocchio::FrameIndex fid_ = 0;
    std::vector<int> axes_;
    std::vector<double> lower_, upper_, q_min_, q_max_, v_max_, times_, start_, tool_, rhs_, cprime_;
    double ws_lo_[3], ws_hi_[3];
    bool has_orientation_ = false;
    Eigen::Matrix3d held_ = Eigen::Matrix3d::Identity();
    double w_ = 0.0, lam2_ = 0.0, tol_ = 0.0, max_step_ = 0.0;
    int64_t seed_iterations_ = 0, sample_steps_ = 0;
    Eigen::VectorXd q_, e_, dq_, x_;
    Eigen::MatrixXd j_, a_;
    pinocchio::Data::Matrix6x jac_;
    Eigen::PartialPivLU<Eigen::MatrixXd> lu_;
    // the job
    Mat pos_owner_, vel_owner_, acc_owner_;
    Arr3 coef_owner_;
    Vec seed_owner_;
    double *pos_ = nullptr, *vel_ = nullptr, *acc_ = nullptr, *coef_ = nullptr, *seed_ = nullptr;
    bool cartesian_ = false, preview_ = false, found_ = false;
    int stage_ = SEED;
    int64_t mark_ = 0;
    // the thread
    std::atomic<int> state_{IDLE};
    std::atomic<bool> cancel_{false};
    std::atomic<bool> in_thread_{false};
    std::atomic<int> priority_{0};
    std::atomic<int> applied_{0};
    std::mutex mu_;
    std::condition_variable cv_;
    bool pending_ = false, quit_ = false;
    std::thread worker_;
};

void bind_path_planner(nb::module_& m) {
    m.attr("PLAN_REPORT_SIZE") = static_cast<int>(REPORT_SIZE);
    nb::class_<PathPlanner>(m, "PathPlanner")
        .def(nb::init<Ints, ConstMat, ConstArr3, Ints, int64_t, ConstMat, Ints, Vec, Vec, ConstMat,
                      double, double, double, int64_t, int64_t, double, Vec, Vec, Vec, Vec, Vec,
                      Vec, Vec>(),
             nb::arg("joint_types"), nb::arg("joint_axes"), nb::arg("joint_placements"),
             nb::arg("joint_parents"), nb::arg("frame_joint"), nb::arg("frame_placement"),
             nb::arg("task_axes"), nb::arg("lower"), nb::arg("upper"), nb::arg("orientation"),
             nb::arg("orientation_weight"), nb::arg("damping"), nb::arg("tol"),
             nb::arg("seed_iterations"), nb::arg("sample_steps"), nb::arg("max_step"),
             nb::arg("times"), nb::arg("q_min"), nb::arg("q_max"), nb::arg("v_max"),
             nb::arg("workspace_min"), nb::arg("workspace_max"), nb::arg("report"))
        .def("begin", &PathPlanner::begin, nb::arg("pos"), nb::arg("vel"), nb::arg("acc"),
             nb::arg("coef"), nb::arg("seed"), nb::arg("start"), nb::arg("first"),
             nb::arg("cartesian"), nb::arg("preview"))
        .def("run", &PathPlanner::run, nb::arg("until_ns"))
        .def("launch", &PathPlanner::launch)
        .def("poll", &PathPlanner::poll)
        .def("busy", &PathPlanner::busy)
        .def("cancel", &PathPlanner::cancel)
        .def("set_priority", &PathPlanner::set_priority, nb::arg("priority"))
        .def("applied_priority", &PathPlanner::applied_priority);
}

}  // namespace coachd
