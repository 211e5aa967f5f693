// The loop's pacing sleep with the interpreter released, telling when the kernel woke the
// thread: the time from that wake-up to Python running again is the wait for the GIL
// (another thread of the daemon held it), which Python's own sleep cannot tell apart from
// a late wake-up (the kernel, or the hypervisor, not running the thread in time).
//
// And the hypervisor's share: a sampler thread (normal scheduling, never the GIL) reads each
// CPU's steal time from /proc/stat a few hundred times a second into arrays the caller owns,
// so a late wake-up can be checked against what the hypervisor took from that CPU meanwhile.
#include "common.hpp"

#include <fcntl.h>
#include <pthread.h>
#include <sched.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdlib>
#include <ctime>
#include <thread>
#include <vector>

namespace coachd {
namespace {

// Sleep until the CLOCK_MONOTONIC instant deadline_ns; returns the clock at wake-up, read
// before the GIL is taken back.
int64_t sleep_until(int64_t deadline_ns) {
    nb::gil_scoped_release released;
    timespec ts;
    ts.tv_sec = static_cast<time_t>(deadline_ns / 1000000000);
    ts.tv_nsec = static_cast<long>(deadline_ns % 1000000000);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
    }
    return now_ns();
}

int current_cpu() { return sched_getcpu(); }

using IMat = nb::ndarray<int64_t, nb::numpy, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// Per-CPU steal (/proc/stat's 8th value of each "cpuN" line, in clock ticks) sampled every
// period_ns into a ring: t[k] the clock of sample k, steal[k, cpu] the counters then.
class StealSampler {
  public:
    StealSampler(IVec t, IMat steal, int64_t period_ns)
        : t_(t), steal_(steal), cap_(t.shape(0)), cpus_(steal.shape(1)), period_ns_(period_ns) {
        if (steal.shape(0) != cap_ || cap_ == 0) throw std::invalid_argument("t and steal: same rows");
        if (period_ns <= 0) throw std::invalid_argument("period_ns must be positive");
        fd_ = ::open("/proc/stat", O_RDONLY | O_CLOEXEC);
        if (fd_ < 0) throw std::runtime_error("/proc/stat cannot be read");
        buf_.resize(1 << 16);
        if (!sample(0)) {
            ::close(fd_);
            throw std::runtime_error("/proc/stat has no per-CPU steal time");
        }
        count_.store(1, std::memory_order_release);
        worker_ = std::thread([this] { serve(); });
    }

    ~StealSampler() {
        stop();
        ::close(fd_);
    }

    StealSampler(const StealSampler&) = delete;
    StealSampler& operator=(const StealSampler&) = delete;

    void stop() {
        quit_.store(true);
        if (worker_.joinable()) worker_.join();
    }

    // samples taken so far (the ring holds the last rows of them)
    int64_t count() const { return count_.load(std::memory_order_acquire); }

  private:
    void serve() {
        sched_param sp{};  // never real-time, whoever started it (the loop may already be)
        pthread_setschedparam(pthread_self(), SCHED_OTHER, &sp);
        int64_t next = now_ns();
        while (!quit_.load()) {
            next += period_ns_;
            timespec ts{static_cast<time_t>(next / 1000000000), static_cast<long>(next % 1000000000)};
            while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
            }
            const int64_t k = count_.load(std::memory_order_relaxed);
            if (sample(static_cast<size_t>(k % cap_))) count_.store(k + 1, std::memory_order_release);
            const int64_t now = now_ns();
            if (now - next > 10 * period_ns_) next = now;  // was not run for long: no burst
        }
    }

    // one read of /proc/stat into row `row`; false if it holds no "cpuN" line
    bool sample(size_t row) {
        const ssize_t n = ::pread(fd_, buf_.data(), buf_.size() - 1, 0);
        if (n <= 0) return false;
        const int64_t t = now_ns();
        buf_[static_cast<size_t>(n)] = '\0';
        int64_t* out = steal_.data() + row * cpus_;
        for (size_t c = 0; c < cpus_; ++c) out[c] = -1;
        bool any = false;
        const char* p = buf_.data();
        while (*p) {
            if (p[0] == 'c' && p[1] == 'p' && p[2] == 'u' && p[3] >= '0' && p[3] <= '9') {
                char* end = nullptr;
                const long cpu = std::strtol(p + 3, &end, 10);
                long long v = 0;
                for (int f = 0; f < 8 && end; ++f) v = std::strtoll(end, &end, 10);
                if (cpu >= 0 && static_cast<size_t>(cpu) < cpus_) out[cpu] = v, any = true;
                p = end;
            }
            while (*p && *p != '\n') ++p;
            if (*p) ++p;
        }
        t_.data()[row] = t;
        return any;
    }

    IVec t_;
    IMat steal_;
    size_t cap_, cpus_;
    int64_t period_ns_;
    int fd_ = -1;
    std::vector<char> buf_;
    std::atomic<int64_t> count_{0};
    std::atomic<bool> quit_{false};
    std::thread worker_;
};

}  // namespace

void bind_pacing(nb::module_& m) {
    m.def("sleep_until", &sleep_until, nb::arg("deadline_ns"),
          "Sleep to a time.perf_counter_ns() instant, the GIL released; the clock at wake-up.");
    m.def("current_cpu", &current_cpu, "The CPU the calling thread runs on (sched_getcpu).");
    nb::class_<StealSampler>(m, "StealSampler")
        .def(nb::init<IVec, IMat, int64_t>(), nb::arg("t"), nb::arg("steal"), nb::arg("period_ns"))
        .def("stop", &StealSampler::stop, nb::call_guard<nb::gil_scoped_release>())
        .def("count", &StealSampler::count);
}

}  // namespace coachd
