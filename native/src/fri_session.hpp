// The FRI session's steady state, compiled: one call per robot message (SessionStep.receive)
// and one per command (SessionStep.write). Included by fri_codec.cpp after its codec classes.
//
// Python's FriSession (coachd/drivers/kuka_fri/session.py) is the reference and owns every
// decision that is not the steady state: the first message, a new kept layout (a change of
// session state, quality, mode, ...), a counter gap beyond the window, a duplicate or an
// out-of-stream counter, braking, any fault. It shares its counters and flags with this class
// through one int64 array (FriSession.registers, indices R_* there and here) and judges each
// message it takes in full: when the message was steady (no fault, not braking) it writes the
// layout's id to R_STEADY_LAYOUT and what the next one is answered with to R_REPLY_KIND.
// A message of that layout with the next counter (1…window ahead) from the pinned robot is
// then taken here with exactly the session's arithmetic; anything else returns SLOW and the
// datagram (still in rx) goes to Python. Tests hold both codecs to the same replies, counters
// and joint states on the same datagrams.
//
// Real-time rules as for the codec: no allocation, no lock, no Python object; it runs without
// the GIL.
namespace fri_session {

enum Register {
  R_LAST_SEQ, R_CANDIDATE, R_LOST, R_RECEIVED, R_REPLIES, R_SINCE_REPLY, R_REPLY_SEQ,
  R_MULTIPLIER, R_WINDOW, R_COMMANDING, R_HISTORY_N, R_STEADY_LAYOUT, R_REPLY_KIND, R_DEFER,
  R_PENDING, R_PENDING_SEQ, R_PENDING_REFLECTED, R_PENDING_JOINTS, R_SENT, R_SEND_NS,
  R_TX_NS, R_SEND_ERRNO, R_PEER_IP, R_PEER_PORT, R_STEP_NS, N_REGISTERS
};
enum ReplyKind { REPLY_NONE, REPLY_HEADER, REPLY_IPO, REPLY_TARGET, REPLY_HELD };
enum Clock { C_STAMP, C_HAS_STAMP };  // FriSession.clock
// the driver's joint-state clock: its monotonic origin (s), the previous sample's time, whether
// there is one, this sample's time
enum JointClock { J_T0, J_PREV_T, J_HAVE_PREV, J_T };
// what receive() did (>= 0), besides -errno
enum Outcome { SLOW = 0, TAKEN = 1, REPLIED = 2, DEFERRED = 3, SEND_FAILED = 4 };

}  // namespace fri_session

class SessionStep {
 public:
  SessionStep(DatagramReceiver& receiver, MonitoringReader& reader, CommandWriter& writer,
              I64Vec registers, Vec clock, Vec joint_clock, U64Vec counters, Vec decoded_measured,
              Vec decoded_ipo, Vec measured, Vec ipo, Vec position, Vec target, Vec history,
              Vec state_q, Vec state_qd, Vec prev_q, int n_joints)
      : receiver_(receiver), reader_(reader), writer_(writer), regs_(registers), clock_(clock),
        joint_clock_(joint_clock), counters_(counters), decoded_measured_(decoded_measured),
        decoded_ipo_(decoded_ipo), measured_(measured), ipo_(ipo), position_(position),
        target_(target), history_(history), state_q_(state_q), state_qd_(state_qd),
        prev_q_(prev_q), n_(n_joints) {
    using namespace fri_session;
    if (registers.shape(0) != N_REGISTERS) throw std::invalid_argument("SessionStep: registers");
    if (clock.shape(0) != 2 || joint_clock.shape(0) != 4 || counters.shape(0) != 4)
      throw std::invalid_argument("SessionStep: clock holds 2, joint_clock 4, counters 4");
    for (const Vec* v : {&decoded_measured, &decoded_ipo, &measured, &ipo, &position, &target,
                         &state_q, &state_qd, &prev_q})
      if (v->shape(0) != size_t(n_joints))
        throw std::invalid_argument("SessionStep: joint buffers hold n_joints values");
    if (history.shape(0) != 3 * size_t(n_joints))
      throw std::invalid_argument("SessionStep: history holds 3 × n_joints (flattened)");
  }

  // One datagram: received (recvmsg, the kernel's stamp), and if it is the steady state's,
  // read, judged, answered (at once, or left pending for write() while commanding) and turned
  // into the joint state. -errno from the receive; SLOW: Python takes the datagram, in
  // rx[0:last_length]. Runs without the GIL: an immediate reply is sent before Python runs.
  int receive(int fd) {
    using namespace fri_session;
    int64_t* r = regs_.data();
    int n = receiver_.receive(fd);
    if (n < 0) return n;
    length_ = n;
    const int64_t* st = receiver_.stamps();
    if (r[R_STEADY_LAYOUT] < 0 || st[3] != r[R_PEER_IP] || st[4] != r[R_PEER_PORT]) return SLOW;
    int id = reader_.read(n);
    if (id < 0 || id != r[R_STEADY_LAYOUT]) return SLOW;
    const uint64_t* c = counters_.data();
    int64_t last = r[R_LAST_SEQ];
    uint64_t ahead = (c[0] - uint64_t(last)) & 0xFFFFFFFFu;
    if (last < 0 || ahead == 0 || ahead > uint64_t(r[R_WINDOW])) return SLOW;
    // FriSession._judge, a message 1…window ahead; then observe() of a steady message
    r[R_LOST] += int64_t(ahead) - 1;
    r[R_LAST_SEQ] = int64_t(c[0]);
    r[R_CANDIDATE] = -1;
    r[R_RECEIVED] += 1;
    r[R_SINCE_REPLY] += 1;
    double* ck = clock_.data();
    bool stamped = reader_.last_has_stamp();
    ck[C_STAMP] = stamped ? double(c[2]) + double(c[3]) * 1e-9 : 0.0;
    ck[C_HAS_STAMP] = stamped ? 1.0 : 0.0;
    std::memcpy(measured_.data(), decoded_measured_.data(), sizeof(double) * n_);
    if (reader_.last_has_ipo()) std::memcpy(ipo_.data(), decoded_ipo_.data(), sizeof(double) * n_);
    int outcome = TAKEN;
    // FriSession.reply() (not braking: a braking session is never steady)
    if (r[R_SINCE_REPLY] >= r[R_MULTIPLIER]) {
      r[R_SINCE_REPLY] = 0;
      int64_t kind = r[R_REPLY_KIND];
      if (kind != REPLY_NONE) {
        if (kind == REPLY_IPO) std::memcpy(position_.data(), ipo_.data(), sizeof(double) * n_);
        if (kind == REPLY_TARGET)
          std::memcpy(position_.data(), target_.data(), sizeof(double) * n_);
        int64_t sequence = r[R_REPLY_SEQ];
        r[R_REPLY_SEQ] = (sequence + 1) & 0xFFFFFFFF;
        r[R_REPLIES] += 1;
        r[R_PENDING] = 1;
        r[R_PENDING_SEQ] = sequence;
        r[R_PENDING_REFLECTED] = r[R_LAST_SEQ];
        r[R_PENDING_JOINTS] = kind >= REPLY_IPO;
        if (r[R_DEFER]) {
          outcome = DEFERRED;
        } else {
          outcome = flush(fd) < 0 ? SEND_FAILED : REPLIED;
        }
      }
    }
    sample(stamped ? ck[C_STAMP] : 0.0, stamped);
    r[R_STEP_NS] = now_ns(CLOCK_MONOTONIC);
    return outcome;
  }

  // FriDriver.write's command while commanding (the driver is ACTIVE): FriSession.command(q),
  // then the pending reply carries q (if it carries joints and the session commands). Then the
  // pending reply, if any, is sent: as flush().
  int write(int fd, Vec q, bool active) {
    using namespace fri_session;
    int64_t* r = regs_.data();
    if (active) {
      if (q.shape(0) != size_t(n_)) throw std::invalid_argument("SessionStep.write: q");
      const double* src = q.data();
      double* h = history_.data();
      std::memcpy(target_.data(), src, sizeof(double) * n_);
      std::memmove(h + 2 * n_, h + n_, sizeof(double) * n_);
      std::memmove(h + n_, h, sizeof(double) * n_);
      std::memcpy(h, src, sizeof(double) * n_);
      r[R_HISTORY_N] = r[R_HISTORY_N] + 1 < 3 ? r[R_HISTORY_N] + 1 : 3;
      if (r[R_PENDING] && r[R_PENDING_JOINTS] && r[R_COMMANDING])
        std::memcpy(position_.data(), src, sizeof(double) * n_);
    }
    return flush(fd);
  }

  // Send the pending reply (FriDriver._flush): 1 sent, 0 nothing to send, -errno (also in
  // R_SEND_ERRNO) if the send failed.
  int flush(int fd) {
    using namespace fri_session;
    int64_t* r = regs_.data();
    if (!r[R_PENDING]) return 0;
    r[R_PENDING] = 0;
    if (r[R_PEER_PORT] < 0) return 0;  // nobody to answer (as the driver's _send)
    bool joints = r[R_PENDING_JOINTS] != 0;
    if (joints) std::memcpy(writer_.joints(), position_.data(), sizeof(double) * n_);
    r[R_SEND_NS] = now_ns(CLOCK_MONOTONIC);
    int sent = writer_.send(fd, uint32_t(r[R_PENDING_SEQ]), uint32_t(r[R_PENDING_REFLECTED]),
                            joints);
    if (sent < 0) {
      r[R_SEND_ERRNO] = -sent;
      return sent;
    }
    r[R_TX_NS] = now_ns(CLOCK_MONOTONIC);
    r[R_SENT] += 1;
    return 1;
  }

  int last_length() const { return length_; }

 private:
  // FriDriver's joint state of a fresh message: q = measured, qd by the difference to the last
  // sample over the robot's clock (else the driver's monotonic clock since configure)
  void sample(double stamp, bool stamped) {
    using namespace fri_session;
    double* j = joint_clock_.data();
    double t = stamped ? stamp : double(now_ns(CLOCK_MONOTONIC)) * 1e-9 - j[J_T0];
    double* q = state_q_.data();
    double* prev = prev_q_.data();
    std::memcpy(q, measured_.data(), sizeof(double) * n_);
    if (j[J_HAVE_PREV] != 0.0 && t > j[J_PREV_T]) {
      double dt = t - j[J_PREV_T];
      double* qd = state_qd_.data();
      for (int k = 0; k < n_; ++k) qd[k] = (q[k] - prev[k]) / dt;
    }
    std::memcpy(prev, q, sizeof(double) * n_);
    j[J_PREV_T] = t;
    j[J_HAVE_PREV] = 1.0;
    j[J_T] = t;
  }

  DatagramReceiver& receiver_;
  MonitoringReader& reader_;
  CommandWriter& writer_;
  I64Vec regs_;
  Vec clock_, joint_clock_;
  U64Vec counters_;
  Vec decoded_measured_, decoded_ipo_, measured_, ipo_, position_, target_, history_, state_q_,
      state_qd_, prev_q_;
  int n_;
  int length_ = 0;
};
