// The packet codec's per-packet work in C++ (wbc/link/packets.py documents the wire format and wraps this).
//
// encode: header (with the session id) + payload fields + flags packed little-endian, then the CRC-32 of every
// byte before it; decode: the checks of the module docstring in its order (size, magic, version, kind,
// checksum, tag, session, finiteness, rotation), then the fields, written only when every check passed. A
// payload field is either float64 values (checked finite) or raw bytes (nonces: not checked). The HMAC tag
// itself is computed by Python's hmac (OpenSSL); the kernel compares it in constant time at its place in
// the order.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "robots/numerics/mat3.hpp"

namespace py = pybind11;

namespace {

/// Why decode (or encode) refused: exported by name (py::enum_ below) and paired with
/// wbc.link.packets.RejectReason by member name, so reordering either enum cannot remap them (0: valid).
enum Reason : int {
  kValid = 0,
  kSize,
  kMagic,
  kVersion,
  kKind,
  kChecksum,
  kAuth,
  kSession,
  kNonFinite,
  kRotation,
};

constexpr int kHeaderSize = 40;  // u16 magic, u8 version, u8 kind, u32 seq, u64 session, 3 × f64 stamps
constexpr int kTagSize = 16;

/// zlib's CRC-32 (reflected, polynomial 0xEDB88320, initial and final XOR 0xFFFFFFFF).
class Crc32 {
 public:
  Crc32() {
    for (std::uint32_t n = 0; n < 256; ++n) {
      std::uint32_t c = n;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      table_[n] = c;
    }
  }
  std::uint32_t operator()(const std::uint8_t* data, std::size_t n) const {
    std::uint32_t c = 0xFFFFFFFFu;
    for (std::size_t i = 0; i < n; ++i) c = table_[(c ^ data[i]) & 0xFF] ^ (c >> 8);
    return c ^ 0xFFFFFFFFu;
  }

 private:
  std::array<std::uint32_t, 256> table_{};
};

template <typename T>
T load(const std::uint8_t* p) {  // little-endian host (x86-64, aarch64)
  T value;
  std::memcpy(&value, p, sizeof(T));
  return value;
}

template <typename T>
void store(std::uint8_t* p, T value) {
  std::memcpy(p, &value, sizeof(T));
}

class PacketKernel {
 public:
  /// ``sizes``: the element count of each payload field in order; ``raw``: per field, true for raw bytes
  /// (uint8), false for float64 values; ``rotation_array``: the index of the 3×3 float rotation among
  /// them, or −1.
  PacketKernel(int magic, int version, int kind, std::vector<int> sizes, std::vector<bool> raw, int rotation_array,
               double rotation_tol, bool keyed)
      : magic_(magic), version_(version), kind_(kind), sizes_(std::move(sizes)), raw_(std::move(raw)),
        rotation_tol_(rotation_tol), keyed_(keyed) {
    if (raw_.size() != sizes_.size()) throw std::invalid_argument("PacketKernel: one raw flag per field");
    for (std::size_t k = 0; k < sizes_.size(); ++k) {
      offsets_.push_back(payload_size_);
      if (static_cast<int>(k) == rotation_array) rotation_offset_ = payload_size_;
      payload_size_ += sizes_[k] * (raw_[k] ? 1 : 8);
    }
    flags_offset_ = kHeaderSize + payload_size_;
    crc_offset_ = flags_offset_ + 4;
    size_ = crc_offset_ + 4 + (keyed_ ? kTagSize : 0);
    payload_.resize(payload_size_);
    targets_.resize(sizes_.size());
  }

  int size() const { return size_; }

  /// Pack into ``out`` (a writable buffer of size() bytes, the tag left to the caller). Returns 0, or
  /// nothing written and kSize (a field is not a C-contiguous array of its type and size), kNonFinite (a
  /// stamp or float value is NaN/inf) or kRotation (not a proper rotation).
  int encode(const py::buffer& out, std::uint32_t seq, std::uint64_t session, double t_send, double t_echo,
             double t_hold, const py::tuple& arrays, std::uint32_t flags) {
    if (!gather(arrays)) return kSize;
    if (!(std::isfinite(t_send) && std::isfinite(t_echo) && std::isfinite(t_hold))) return kNonFinite;
    const int reason = payload_reason(payload_.data());
    if (reason != kValid) return reason;
    py::buffer_info info = out.request(true);
    if (info.size * info.itemsize != size_) throw std::invalid_argument("encode: the buffer has the wrong size");
    auto* p = static_cast<std::uint8_t*>(info.ptr);
    store<std::uint16_t>(p, static_cast<std::uint16_t>(magic_));
    p[2] = static_cast<std::uint8_t>(version_);
    p[3] = static_cast<std::uint8_t>(kind_);
    store<std::uint32_t>(p + 4, seq);
    store<std::uint64_t>(p + 8, session);
    store<double>(p + 16, t_send);
    store<double>(p + 24, t_echo);
    store<double>(p + 32, t_hold);
    if (payload_size_ > 0) std::memcpy(p + kHeaderSize, payload_.data(), payload_size_);
    store<std::uint32_t>(p + flags_offset_, flags);
    store<std::uint32_t>(p + crc_offset_, crc_(p, crc_offset_));
    return kValid;
  }

  /// Check ``data`` in the documented order; on success fill ``header`` (seq, t_send, t_echo, t_hold,
  /// flags as float64) and the payload arrays. Returns the first failed Reason (nothing written then).
  /// ``session`` is the session id the packet must carry; ``tag`` the expected HMAC tag (keyed codecs,
  /// given when the size is right) or None.
  int decode(const py::buffer& data, std::uint64_t session, const py::array& header, const py::tuple& arrays,
             const py::object& tag) {
    py::buffer_info info = data.request();
    const auto* p = static_cast<const std::uint8_t*>(info.ptr);
    const py::ssize_t n = info.size * info.itemsize;
    if (n < kHeaderSize) return kSize;
    if (load<std::uint16_t>(p) != magic_) return kMagic;
    if (p[2] != version_) return kVersion;
    if (p[3] != kind_) return kKind;
    if (n != size_) {
      if ((keyed_ && n == size_ - kTagSize) || (!keyed_ && n == size_ + kTagSize)) return kAuth;
      return kSize;
    }
    if (crc_(p, crc_offset_) != load<std::uint32_t>(p + crc_offset_)) return kChecksum;
    if (keyed_) {
      if (tag.is_none()) throw std::invalid_argument("decode: a keyed codec needs the expected tag");
      const std::string expected = tag.cast<std::string>();
      if (expected.size() != kTagSize) throw std::invalid_argument("decode: the tag must have 16 bytes");
      unsigned difference = 0;  // constant time: every byte compared
      for (int k = 0; k < kTagSize; ++k)
        difference |= static_cast<unsigned>(static_cast<std::uint8_t>(expected[k]) ^ p[crc_offset_ + 4 + k]);
      if (difference != 0) return kAuth;
    }
    if (load<std::uint64_t>(p + 8) != session) return kSession;
    const double t_send = load<double>(p + 16), t_echo = load<double>(p + 24), t_hold = load<double>(p + 32);
    if (!(std::isfinite(t_send) && std::isfinite(t_echo) && std::isfinite(t_hold))) return kNonFinite;
    if (payload_size_ > 0) std::memcpy(payload_.data(), p + kHeaderSize, payload_size_);
    const int reason = payload_reason(payload_.data());
    if (reason != kValid) return reason;
    double* values = static_cast<double*>(writable(header, 5, false, "header"));
    if (static_cast<std::size_t>(py::len(arrays)) != sizes_.size())
      throw std::invalid_argument("decode: one array per payload field");
    for (std::size_t k = 0; k < sizes_.size(); ++k)
      targets_[k] = writable(arrays[k], sizes_[k], raw_[k], "payload array");
    values[0] = load<std::uint32_t>(p + 4);
    values[1] = t_send;
    values[2] = t_echo;
    values[3] = t_hold;
    values[4] = load<std::uint32_t>(p + flags_offset_);
    for (std::size_t k = 0; k < sizes_.size(); ++k)
      std::memcpy(targets_[k], payload_.data() + offsets_[k], sizes_[k] * (raw_[k] ? 1 : 8));
    return kValid;
  }

 private:
  static bool is_array(const py::handle& object, int size, bool raw) {
    if (raw ? !py::isinstance<py::array_t<std::uint8_t>>(object) : !py::isinstance<py::array_t<double>>(object))
      return false;
    const auto array = py::reinterpret_borrow<py::array>(object);
    return (array.flags() & py::array::c_style) && array.size() == size;
  }

  static void* writable(const py::handle& object, int size, bool raw, const char* name) {
    if (!is_array(object, size, raw))
      throw std::invalid_argument(std::string("decode: ") + name + " must be a C-contiguous " +
                                  (raw ? "uint8" : "float64") + " array of " + std::to_string(size) + " values");
    return py::reinterpret_borrow<py::array>(object).mutable_data();
  }

  /// Copy the payload arrays into payload_; false if one is not an array of its field's type and size.
  bool gather(const py::tuple& arrays) {
    if (static_cast<std::size_t>(py::len(arrays)) != sizes_.size()) return false;
    for (std::size_t k = 0; k < sizes_.size(); ++k) {
      if (!is_array(arrays[k], sizes_[k], raw_[k])) return false;
      std::memcpy(payload_.data() + offsets_[k], py::reinterpret_borrow<py::array>(arrays[k]).data(),
                  sizes_[k] * (raw_[k] ? 1 : 8));
    }
    return true;
  }

  int payload_reason(const std::uint8_t* payload) const {
    for (std::size_t k = 0; k < sizes_.size(); ++k) {
      if (raw_[k]) continue;
      for (int i = 0; i < sizes_[k]; ++i)
        if (!std::isfinite(load<double>(payload + offsets_[k] + 8 * i))) return kNonFinite;
    }
    if (rotation_offset_ >= 0) {
      double rotation[9];
      std::memcpy(rotation, payload + rotation_offset_, sizeof rotation);
      if (mat3::rotation_defect(rotation) > rotation_tol_) return kRotation;
    }
    return kValid;
  }

  int magic_, version_, kind_;
  std::vector<int> sizes_;
  std::vector<bool> raw_;
  std::vector<int> offsets_;  // byte offset of each field in the payload
  int payload_size_ = 0, rotation_offset_ = -1, flags_offset_ = 0, crc_offset_ = 0, size_ = 0;
  double rotation_tol_;
  bool keyed_;
  std::vector<std::uint8_t> payload_;
  std::vector<void*> targets_;  // decode's destinations, checked before any is written
  Crc32 crc_;
};

}  // namespace

PYBIND11_MODULE(_packet_kernel, m) {
  m.doc() = "The packet codec's per-packet work (wbc/link/packets.py documents the wire format).";
  m.attr("TAG_SIZE") = kTagSize;
  m.attr("HEADER_SIZE") = kHeaderSize;
  py::enum_<Reason>(m, "Reason", "What encode and decode return: VALID, or RejectReason by member name.")
      .value("VALID", kValid)
      .value("SIZE", kSize)
      .value("MAGIC", kMagic)
      .value("VERSION", kVersion)
      .value("KIND", kKind)
      .value("CHECKSUM", kChecksum)
      .value("AUTH", kAuth)
      .value("SESSION", kSession)
      .value("NONFINITE", kNonFinite)
      .value("ROTATION", kRotation);
  py::class_<PacketKernel>(m, "PacketKernel")
      .def(py::init<int, int, int, std::vector<int>, std::vector<bool>, int, double, bool>(), py::arg("magic"),
           py::arg("version"), py::arg("kind"), py::arg("sizes"), py::arg("raw"), py::arg("rotation_array"),
           py::arg("rotation_tol"), py::arg("keyed"))
      .def_property_readonly("size", &PacketKernel::size)
      .def("encode", &PacketKernel::encode)
      .def("decode", &PacketKernel::decode);
}
