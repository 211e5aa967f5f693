// The KUKA FRI driver's per-cycle codec, compiled: the monitoring message read by a kept
// layout, and the command message written and sent. Python (coachd.drivers.kuka_fri) keeps
// the full decoder, learns the layouts and hands each one over here; it also keeps a
// pure-Python reference of exactly these two steps (fast_decode.py, command_template.py), and
// tests hold the two to identical values and bytes.
//
// Real-time rules for read(), send() and receive(): no allocation, no lock, no Python object,
// one system call (sendto, recvmsg). Every buffer is a numpy array handed over once at
// construction.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/string.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <time.h>

#include <array>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

namespace nb = nanobind;

using Vec = nb::ndarray<double, nb::numpy, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Bytes = nb::ndarray<uint8_t, nb::numpy, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using U64Vec = nb::ndarray<uint64_t, nb::numpy, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using I64Vec = nb::ndarray<int64_t, nb::numpy, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

namespace {

constexpr uint32_t kCommandId = 0x34001;  // FRICommandMessage's header.messageIdentifier
constexpr int kNoLayout = -1, kCrcMismatch = -2, kMeasuredNotFinite = -3, kIpoNotFinite = -4;

uint32_t crc_table[256];

void init_crc_table() {  // the standard CRC-32 (zlib.crc32): reflected, polynomial 0xEDB88320
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    crc_table[i] = c;
  }
}

uint32_t crc32(const uint8_t* p, size_t n) {
  uint32_t c = 0xFFFFFFFFu;
  for (size_t i = 0; i < n; ++i) c = crc_table[(c ^ p[i]) & 0xFF] ^ (c >> 8);
  return c ^ 0xFFFFFFFFu;
}

uint64_t varint_at(const uint8_t* p, int start, int stop) {  // length fixed by the layout
  uint64_t value = 0;
  int shift = 0;
  for (int i = start; i < stop; ++i, shift += 7) value |= uint64_t(p[i] & 0x7F) << shift;
  return value;
}

int put_varint(uint8_t* p, uint64_t value) {
  int n = 0;
  while (value >= 0x80) {
    p[n++] = uint8_t((value & 0x7F) | 0x80);
    value >>= 7;
  }
  p[n++] = uint8_t(value);
  return n;
}

int varint_length(uint64_t value) {
  int n = 1;
  while (value >= 0x80) {
    value >>= 7;
    ++n;
  }
  return n;
}

uint32_t le32(const uint8_t* p) {
  return uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24;
}

void put_le32(uint8_t* p, uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = uint8_t(v >> (8 * i));
}

double le_double(const uint8_t* p) {  // x86-64 and aarch64 are little-endian, as FRI is
  double d;
  std::memcpy(&d, p, sizeof d);
  return d;
}

struct Layout {
  int id, length;
  std::vector<uint8_t> mask, expected;
  int seq[2], refl[2], sec[2], nsec[2];  // varint spans; sec[0] < 0: no time stamp
  int measured, ipo;                      // the first key byte of n × (0x09, double); -1: none
};

class MonitoringReader {
 public:
  MonitoringReader(Bytes rx, Vec measured, Vec ipo, U64Vec counters, int n_joints, bool framed)
      : rx_(rx), measured_(measured), ipo_(ipo), counters_(counters), n_(n_joints),
        framed_(framed), scratch_(2 * size_t(n_joints)) {
    if (measured.shape(0) != size_t(n_joints) || ipo.shape(0) != size_t(n_joints))
      throw std::invalid_argument("MonitoringReader: joint buffers must hold n_joints values");
    if (counters.shape(0) != 4)
      throw std::invalid_argument("MonitoringReader: counters holds 4 values");
  }

  void add(int id, nb::bytes mask, nb::bytes expected, std::array<int, 8> spans, int measured,
           int ipo) {
    Layout l;
    l.id = id;
    l.length = int(mask.size());
    if (expected.size() != mask.size() || size_t(l.length) > rx_.shape(0))
      throw std::invalid_argument("MonitoringReader.add: mask and expected differ in length");
    auto m = static_cast<const uint8_t*>(mask.data());
    auto e = static_cast<const uint8_t*>(expected.data());
    l.mask.assign(m, m + l.length);
    l.expected.assign(e, e + l.length);
    const int* s = spans.data();
    l.seq[0] = s[0], l.seq[1] = s[1], l.refl[0] = s[2], l.refl[1] = s[3];
    l.sec[0] = s[4], l.sec[1] = s[5], l.nsec[0] = s[6], l.nsec[1] = s[7];
    for (int k = 0; k < 8; k += 2) {
      bool absent = k >= 4 && s[k] < 0;  // the time stamp is optional, the counters are not
      if (!absent && (s[k] < 0 || s[k] >= s[k + 1] || s[k + 1] > l.length))
        throw std::invalid_argument("MonitoringReader.add: a varint span outside the message");
    }
    for (int at : {measured, ipo})
      if (at >= 0 && at + 9 * n_ > l.length)
        throw std::invalid_argument("MonitoringReader.add: joints outside the message");
    l.measured = measured;
    l.ipo = ipo;
    layouts_.insert(layouts_.begin(), std::move(l));  // newest first, as Python tries them
  }

  void remove(int id) {
    for (auto it = layouts_.begin(); it != layouts_.end(); ++it)
      if (it->id == id) {
        layouts_.erase(it);
        return;
      }
  }

  void clear() { layouts_.clear(); }

  size_t size() const { return layouts_.size(); }

  // The datagram in rx[0:n]: the id of the first kept layout it fits, its counters and joints
  // written to the bound buffers (only once every check passed); else a negative code.
  int read(int n) const {
    if (n <= 0 || size_t(n) > rx_.shape(0)) return kNoLayout;
    const uint8_t* p = rx_.data();
    for (const Layout& l : layouts_) {
      if (l.length != n || !fits(l, p)) continue;
      if (framed_ && le32(p + n - 4) != crc32(p + 4, size_t(n - 8))) return kCrcMismatch;
      double* tmp = scratch_.data();
      if (l.measured >= 0 && !joints(p + l.measured, tmp)) return kMeasuredNotFinite;
      if (l.ipo >= 0 && !joints(p + l.ipo, tmp + n_)) return kIpoNotFinite;
      uint64_t* c = counters_.data();
      c[0] = varint_at(p, l.seq[0], l.seq[1]) & 0xFFFFFFFFu;
      c[1] = varint_at(p, l.refl[0], l.refl[1]) & 0xFFFFFFFFu;
      c[2] = l.sec[0] >= 0 ? varint_at(p, l.sec[0], l.sec[1]) : 0;
      c[3] = l.nsec[0] >= 0 ? varint_at(p, l.nsec[0], l.nsec[1]) : 0;
      if (l.measured >= 0) std::memcpy(measured_.data(), tmp, sizeof(double) * n_);
      if (l.ipo >= 0) std::memcpy(ipo_.data(), tmp + n_, sizeof(double) * n_);
      last_has_stamp_ = l.sec[0] >= 0;
      last_has_ipo_ = l.ipo >= 0;
      return l.id;
    }
    return kNoLayout;
  }

  // what the layout of the last successful read() carried
  bool last_has_stamp() const { return last_has_stamp_; }
  bool last_has_ipo() const { return last_has_ipo_; }

 private:
  static bool fits(const Layout& l, const uint8_t* p) {
    const uint8_t* m = l.mask.data();
    const uint8_t* e = l.expected.data();
    uint8_t diff = 0;
    for (int i = 0; i < l.length; ++i) diff |= uint8_t((p[i] & m[i]) ^ e[i]);
    return diff == 0;
  }

  bool joints(const uint8_t* p, double* out) const {  // p: the first key byte
    double sum = 0.0;
    for (int k = 0; k < n_; ++k) {
      out[k] = le_double(p + 9 * k + 1);
      sum += out[k];
    }
    return std::isfinite(sum);  // NaN or Inf anywhere (or a sum past the double range)
  }

  Bytes rx_;
  Vec measured_, ipo_;
  U64Vec counters_;
  int n_;
  bool framed_;
  mutable std::vector<double> scratch_;
  mutable bool last_has_stamp_ = false, last_has_ipo_ = false;
  std::vector<Layout> layouts_;
};

class CommandWriter {
 public:
  CommandWriter(Bytes tx, Vec joints, int n_joints, bool framed)
      : tx_(tx), joints_(joints), n_(n_joints), framed_(framed) {
    if (joints.shape(0) != size_t(n_joints))
      throw std::invalid_argument("CommandWriter: joints must hold n_joints values");
    int inner = 9 * n_joints;  // jointPosition: n unpacked doubles
    int joint_values = 1 + varint_length(uint64_t(inner)) + inner;
    data_len_ = 1 + varint_length(uint64_t(joint_values)) + joint_values;
    if (tx.shape(0) < size_t(max_length())) throw std::invalid_argument("CommandWriter: tx too small");
    std::memset(&peer_, 0, sizeof peer_);
  }

  double* joints() { return joints_.data(); }

  int max_length() const { return (framed_ ? 8 : 0) + 2 + 1 + 5 + 2 * 6 + data_len_; }

  // The command datagram at tx[0:length]; joints: with commandData.jointPosition = joints.
  int encode(uint32_t sequence, uint32_t reflected, bool joints) {
    uint8_t* p = tx_.data();
    int pos = framed_ ? 4 : 0;
    int header = 1 + varint_length(kCommandId) + 1 + varint_length(sequence) + 1 +
                 varint_length(reflected);
    p[pos++] = 0x0A;  // field 1 (header), length-delimited
    pos += put_varint(p + pos, uint64_t(header));
    p[pos++] = 0x08;  // messageIdentifier
    pos += put_varint(p + pos, kCommandId);
    p[pos++] = 0x10;  // sequenceCounter
    pos += put_varint(p + pos, sequence);
    p[pos++] = 0x18;  // reflectedSequenceCounter
    pos += put_varint(p + pos, reflected);
    if (joints) {
      int inner = 9 * n_;
      p[pos++] = 0x12;  // field 2: commandData
      pos += put_varint(p + pos, uint64_t(1 + varint_length(uint64_t(inner)) + inner));
      p[pos++] = 0x0A;  // its field 1: jointPosition
      pos += put_varint(p + pos, uint64_t(inner));
      const double* q = joints_.data();
      for (int k = 0; k < n_; ++k) {
        p[pos] = 0x09;  // JointValues.value, 64-bit, unpacked (as KUKA's client writes it)
        std::memcpy(p + pos + 1, &q[k], sizeof(double));
        pos += 9;
      }
    }
    if (!framed_) return pos;
    int body = pos - 4;
    put_le32(p, uint32_t(body));
    put_le32(p + pos, crc32(p + 4, size_t(body)));
    return pos + 4;
  }

  void set_peer(const std::string& host, int port) {
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(uint16_t(port));
    if (inet_pton(AF_INET, host.c_str(), &a.sin_addr) != 1)
      throw std::invalid_argument("CommandWriter.set_peer: not an IPv4 address: " + host);
    peer_ = a;
    has_peer_ = true;
  }

  // encode() and one sendto() to the peer: the bytes sent, or -errno.
  int send(int fd, uint32_t sequence, uint32_t reflected, bool joints) {
    if (!has_peer_) return -EDESTADDRREQ;
    int n = encode(sequence, reflected, joints);
    ssize_t sent;
    do {
      sent = ::sendto(fd, tx_.data(), size_t(n), 0, reinterpret_cast<const sockaddr*>(&peer_),
                      sizeof peer_);
    } while (sent < 0 && errno == EINTR);
    return sent < 0 ? -errno : int(sent);
  }

 private:
  Bytes tx_;
  Vec joints_;
  int n_;
  bool framed_;
  int data_len_;
  sockaddr_in peer_;
  bool has_peer_ = false;
};


int64_t now_ns(clockid_t clock) {
  timespec t;
  clock_gettime(clock, &t);
  return int64_t(t.tv_sec) * 1000000000 + t.tv_nsec;
}

// One datagram received into rx with recvmsg, with when it arrived: the kernel's receive
// stamp (SO_TIMESTAMPNS on the socket; CLOCK_REALTIME), moved onto CLOCK_MONOTONIC (Python's
// perf_counter_ns) by the two clocks read together right after the call. The stamps array:
//   [0] recvmsg called, [1] the datagram arrived (0: no kernel stamp), [2] recvmsg returned,
//   [3] the sender's IPv4 address (host order), [4] its port.
// A datagram that arrived before the call waited for the caller (it was busy); one that
// arrived after it waited for the kernel (or the hypervisor) to run the caller.
class DatagramReceiver {
 public:
  DatagramReceiver(Bytes rx, I64Vec stamps) : rx_(rx), stamps_(stamps) {
    if (stamps.shape(0) != 5) throw std::invalid_argument("DatagramReceiver: stamps holds 5");
  }

  // The bytes received, or -errno (-EAGAIN: SO_RCVTIMEO ran out; -EINTR: a signal). Runs
  // without the GIL (the binding releases it), as Python's own socket calls do.
  int receive(int fd) {
    int64_t* s = stamps_.data();
    iovec iov{rx_.data(), rx_.shape(0)};
    msghdr msg{};
    sockaddr_in from{};
    msg.msg_name = &from;
    msg.msg_namelen = sizeof from;
    msg.msg_iov = &iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control_;
    msg.msg_controllen = sizeof control_;
    s[0] = now_ns(CLOCK_MONOTONIC);
    ssize_t n = ::recvmsg(fd, &msg, 0);
    int64_t real = now_ns(CLOCK_REALTIME), mono = now_ns(CLOCK_MONOTONIC);
    if (n < 0) return -errno;
    s[1] = 0;
    s[2] = mono;
    for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c != nullptr; c = CMSG_NXTHDR(&msg, c)) {
      if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS &&
          c->cmsg_len >= CMSG_LEN(sizeof(timespec))) {
        timespec k;
        std::memcpy(&k, CMSG_DATA(c), sizeof k);
        int64_t stamp = int64_t(k.tv_sec) * 1000000000 + k.tv_nsec;
        int64_t arrived = mono - (real - stamp);
        s[1] = arrived < mono ? arrived : mono;  // a clock step must not put it in the future
      }
    }
    s[3] = from.sin_family == AF_INET ? int64_t(ntohl(from.sin_addr.s_addr)) : -1;
    s[4] = from.sin_family == AF_INET ? int64_t(ntohs(from.sin_port)) : -1;
    return int(n);
  }

  const int64_t* stamps() const { return stamps_.data(); }

 private:
  Bytes rx_;
  I64Vec stamps_;
  alignas(cmsghdr) char control_[CMSG_SPACE(sizeof(timespec)) + 64];
};

#include "fri_session.hpp"

}  // namespace

NB_MODULE(_fri, m) {
  init_crc_table();
  m.doc() = "coachd's compiled FRI codec: monitoring read by a kept layout, command write+send";
  m.attr("NO_LAYOUT") = kNoLayout;
  m.attr("CRC_MISMATCH") = kCrcMismatch;
  m.attr("MEASURED_NOT_FINITE") = kMeasuredNotFinite;
  m.attr("IPO_NOT_FINITE") = kIpoNotFinite;
  m.def("crc32", [](nb::bytes data) {
    return crc32(static_cast<const uint8_t*>(data.data()), data.size());
  });
  nb::class_<MonitoringReader>(m, "MonitoringReader")
      .def(nb::init<Bytes, Vec, Vec, U64Vec, int, bool>(), nb::arg("rx"), nb::arg("measured"),
           nb::arg("ipo"), nb::arg("counters"), nb::arg("n_joints"), nb::arg("framed"))
      .def("add", &MonitoringReader::add, nb::arg("id"), nb::arg("mask"), nb::arg("expected"),
           nb::arg("spans"), nb::arg("measured"), nb::arg("ipo"))
      .def("remove", &MonitoringReader::remove)
      .def("clear", &MonitoringReader::clear)
      .def("__len__", &MonitoringReader::size)
      .def("read", &MonitoringReader::read, nb::arg("n"));
  nb::class_<DatagramReceiver>(m, "DatagramReceiver")
      .def(nb::init<Bytes, I64Vec>(), nb::arg("rx"), nb::arg("stamps"))
      .def("receive", &DatagramReceiver::receive, nb::arg("fd"),
           nb::call_guard<nb::gil_scoped_release>());
  m.attr("SLOW") = int(fri_session::SLOW);
  m.attr("TAKEN") = int(fri_session::TAKEN);
  m.attr("REPLIED") = int(fri_session::REPLIED);
  m.attr("DEFERRED") = int(fri_session::DEFERRED);
  m.attr("SEND_FAILED") = int(fri_session::SEND_FAILED);
  m.attr("N_REGISTERS") = int(fri_session::N_REGISTERS);
  nb::class_<SessionStep>(m, "SessionStep")
      .def(nb::init<DatagramReceiver&, MonitoringReader&, CommandWriter&, I64Vec, Vec, Vec, U64Vec,
                    Vec, Vec, Vec, Vec, Vec, Vec, Vec, Vec, Vec, Vec, int>(),
           nb::arg("receiver"), nb::arg("reader"), nb::arg("writer"), nb::arg("registers"),
           nb::arg("clock"), nb::arg("joint_clock"), nb::arg("counters"),
           nb::arg("decoded_measured"), nb::arg("decoded_ipo"), nb::arg("measured"),
           nb::arg("ipo"), nb::arg("position"), nb::arg("target"), nb::arg("history"),
           nb::arg("state_q"), nb::arg("state_qd"), nb::arg("prev_q"), nb::arg("n_joints"),
           nb::keep_alive<1, 2>(), nb::keep_alive<1, 3>(), nb::keep_alive<1, 4>())
      .def("receive", &SessionStep::receive, nb::arg("fd"),
           nb::call_guard<nb::gil_scoped_release>())
      // short and never blocking: the GIL is kept (releasing it would let another thread take
      // it right before the reply goes out)
      .def("write", &SessionStep::write, nb::arg("fd"), nb::arg("q"), nb::arg("active"))
      .def("flush", &SessionStep::flush, nb::arg("fd"))
      .def_prop_ro("last_length", &SessionStep::last_length);
  nb::class_<CommandWriter>(m, "CommandWriter")
      .def(nb::init<Bytes, Vec, int, bool>(), nb::arg("tx"), nb::arg("joints"),
           nb::arg("n_joints"), nb::arg("framed"))
      .def_prop_ro("max_length", &CommandWriter::max_length)
      .def("encode", &CommandWriter::encode, nb::arg("sequence"), nb::arg("reflected"),
           nb::arg("joints"))
      .def("set_peer", &CommandWriter::set_peer, nb::arg("host"), nb::arg("port"))
      .def("send", &CommandWriter::send, nb::arg("fd"), nb::arg("sequence"),
           nb::arg("reflected"), nb::arg("joints"));
}
