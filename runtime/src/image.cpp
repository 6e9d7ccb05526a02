#include "image.hpp"

#include <algorithm>
#include <cfloat>
#include <cmath>

namespace dflow::image {
namespace {

inline std::uint8_t saturate(int v) { return static_cast<std::uint8_t>(std::clamp(v, 0, 255)); }

// OpenCV's saturate_cast<uchar>(float): round half to even, then clamp
inline std::uint8_t saturate(float v) { return saturate(static_cast<int>(std::lrintf(v))); }

// OpenCV's ITU-R BT.601 fixed-point coefficients for YUV -> RGB (20 fractional bits)
constexpr int kShift = 20, kCY = 1220542, kCUB = 2116026, kCUG = -409993, kCVG = -852492, kCVR = 1673527;

// OpenCV's computeResizeAreaTab: the source cells each destination cell covers, with their weights
template <class Tap>
std::vector<Tap> area_taps(int ssize, int dsize, int cn, double scale) {
  std::vector<Tap> tab;
  for (int dx = 0; dx < dsize; dx++) {
    double fsx1 = dx * scale, fsx2 = fsx1 + scale;
    double cell = std::min(scale, ssize - fsx1);
    int sx1 = static_cast<int>(std::ceil(fsx1)), sx2 = static_cast<int>(std::floor(fsx2));
    sx2 = std::min(sx2, ssize - 1);
    sx1 = std::min(sx1, sx2);
    if (sx1 - fsx1 > 1e-3) tab.push_back({dx * cn, (sx1 - 1) * cn, static_cast<float>((sx1 - fsx1) / cell)});
    for (int sx = sx1; sx < sx2; sx++) tab.push_back({dx * cn, sx * cn, static_cast<float>(1.0 / cell)});
    if (fsx2 - sx2 > 1e-3)
      tab.push_back({dx * cn, sx2 * cn, static_cast<float>(std::min(std::min(fsx2 - sx2, 1.), cell) / cell)});
  }
  return tab;
}

}  // namespace

void yuyv_to_rgb(const std::uint8_t* src, int width, int height, std::uint8_t* rgb) {
  // OpenCV's per-pixel products, tabulated once: a table lookup per term, the same integers
  struct Tables {
    int y[256], rv[256], gu[256], gv[256], bu[256];
    std::uint8_t clamp[1536];  // (value >> 20) + 512 -> saturated byte; the sums span -259 to 536
    Tables() {
      for (int i = 0; i < 256; i++) {
        y[i] = std::max(0, i - 16) * kCY;
        rv[i] = (1 << (kShift - 1)) + kCVR * (i - 128);
        gu[i] = kCUG * (i - 128);
        gv[i] = (1 << (kShift - 1)) + kCVG * (i - 128);
        bu[i] = (1 << (kShift - 1)) + kCUB * (i - 128);
      }
      for (int i = 0; i < 1536; i++) clamp[i] = saturate(i - 512);
    }
  };
  static const Tables t;
  const std::size_t pairs = static_cast<std::size_t>(width / 2) * height;
  for (std::size_t i = 0; i < pairs; i++, src += 4, rgb += 6) {
    const int ruv = t.rv[src[3]], guv = t.gu[src[1]] + t.gv[src[3]], buv = t.bu[src[1]];
    const int y0 = t.y[src[0]], y1 = t.y[src[2]];
    rgb[0] = t.clamp[((y0 + ruv) >> kShift) + 512];
    rgb[1] = t.clamp[((y0 + guv) >> kShift) + 512];
    rgb[2] = t.clamp[((y0 + buv) >> kShift) + 512];
    rgb[3] = t.clamp[((y1 + ruv) >> kShift) + 512];
    rgb[4] = t.clamp[((y1 + guv) >> kShift) + 512];
    rgb[5] = t.clamp[((y1 + buv) >> kShift) + 512];
  }
}

void bgr_to_rgb(const std::uint8_t* src, int width, int height, std::uint8_t* rgb) {
  const std::size_t pixels = static_cast<std::size_t>(width) * height;
  for (std::size_t i = 0; i < pixels; i++, src += 3, rgb += 3) {
    rgb[0] = src[2];
    rgb[1] = src[1];
    rgb[2] = src[0];
  }
}

AreaResize::AreaResize(int sw, int sh, int dw, int dh) : sw_(sw), sh_(sh), dw_(dw), dh_(dh) {
  // OpenCV derives the scale from the inverse, and 1/(dw/sw) is not always sw/dw
  const double scale_x = 1. / (static_cast<double>(dw) / sw), scale_y = 1. / (static_cast<double>(dh) / sh);
  const int ix = static_cast<int>(std::lround(scale_x)), iy = static_cast<int>(std::lround(scale_y));
  if (std::abs(scale_x - ix) < DBL_EPSILON && std::abs(scale_y - iy) < DBL_EPSILON) {
    kx_ = ix;
    ky_ = iy;
    return;
  }
  xtab_ = area_taps<Tap>(sw, dw, 3, scale_x);
  ytab_ = area_taps<Tap>(sh, dh, 1, scale_y);
  buf_.resize(static_cast<std::size_t>(dw) * 3);
  sum_.resize(static_cast<std::size_t>(dw) * 3);
}

void AreaResize::operator()(const std::uint8_t* src, std::uint8_t* dst) const {
  const std::size_t sstep = static_cast<std::size_t>(sw_) * 3, dstep = static_cast<std::size_t>(dw_) * 3;
  if (kx_ == 1 && ky_ == 1) {
    std::copy(src, src + sstep * sh_, dst);
  } else if (kx_ == 2 && ky_ == 2) {  // OpenCV's 2x2 path: integer mean, rounded half up
    for (int dy = 0; dy < dh_; dy++) {
      const std::uint8_t *s0 = src + 2 * dy * sstep, *s1 = s0 + sstep;
      std::uint8_t* d = dst + dy * dstep;
      for (int dx = 0; dx < dw_; dx++, s0 += 6, s1 += 6, d += 3)
        for (int c = 0; c < 3; c++) d[c] = static_cast<std::uint8_t>((s0[c] + s0[c + 3] + s1[c] + s1[c + 3] + 2) >> 2);
    }
  } else if (kx_ > 0) {  // other integer scales: the integer sum times 1/area in float
    const float scale = 1.f / static_cast<float>(kx_ * ky_);
    for (int dy = 0; dy < dh_; dy++) {
      std::uint8_t* d = dst + dy * dstep;
      for (int dx = 0; dx < dw_; dx++)
        for (int c = 0; c < 3; c++) {
          int sum = 0;
          for (int y = 0; y < ky_; y++) {
            const std::uint8_t* s = src + (dy * ky_ + y) * sstep + static_cast<std::size_t>(dx) * kx_ * 3 + c;
            for (int x = 0; x < kx_; x++) sum += s[3 * x];
          }
          d[3 * dx + c] = saturate(static_cast<float>(sum) * scale);
        }
    }
  } else {  // the general path: weighted float sums, row by row, in OpenCV's order
    std::fill(sum_.begin(), sum_.end(), 0.f);
    int prev = ytab_.front().dst;
    for (const Tap& row : ytab_) {
      const std::uint8_t* s = src + row.src * sstep;
      std::fill(buf_.begin(), buf_.end(), 0.f);
      for (const Tap& t : xtab_)
        for (int c = 0; c < 3; c++) buf_[t.dst + c] = buf_[t.dst + c] + s[t.src + c] * t.alpha;
      if (row.dst != prev) {
        std::uint8_t* d = dst + prev * dstep;
        for (std::size_t i = 0; i < dstep; i++) {
          d[i] = saturate(sum_[i]);
          sum_[i] = row.alpha * buf_[i];
        }
        prev = row.dst;
      } else {
        for (std::size_t i = 0; i < dstep; i++) sum_[i] += row.alpha * buf_[i];
      }
    }
    std::uint8_t* d = dst + prev * dstep;
    for (std::size_t i = 0; i < dstep; i++) d[i] = saturate(sum_[i]);
  }
}

LinearResize::LinearResize(int sw, int sh, int dw, int dh)
    : sw_(sw), sh_(sh), dw_(dw), dh_(dh), xofs_(dw), yofs_(dh), alpha_(2 * dw), beta_(2 * dh), xmax_(dw) {
  const double scale_x = 1. / (static_cast<double>(dw) / sw), scale_y = 1. / (static_cast<double>(dh) / sh);
  for (int dx = 0; dx < dw; dx++) {
    float fx = static_cast<float>((dx + 0.5) * scale_x - 0.5);
    int sx = static_cast<int>(std::floor(fx));
    fx -= sx;
    if (sx < 0) fx = 0, sx = 0;
    if (sx + 1 >= sw) {
      xmax_ = std::min(xmax_, dx);
      if (sx >= sw - 1) fx = 0, sx = sw - 1;
    }
    xofs_[dx] = sx;
    alpha_[2 * dx] = 1.f - fx;
    alpha_[2 * dx + 1] = fx;
  }
  for (int dy = 0; dy < dh; dy++) {  // rows are clamped when read, the weights are not
    float fy = static_cast<float>((dy + 0.5) * scale_y - 0.5);
    int sy = static_cast<int>(std::floor(fy));
    fy -= sy;
    yofs_[dy] = sy;
    beta_[2 * dy] = 1.f - fy;
    beta_[2 * dy + 1] = fy;
  }
  rows_.resize(2 * static_cast<std::size_t>(dw));
}

void LinearResize::operator()(const float* src, float* dst) const {
  // each source row is resampled across once and kept while the next destination rows use it
  float* r[2] = {rows_.data(), rows_.data() + dw_};
  int held[2] = {-1, -1};
  auto across = [&](int sy, float* out) {
    const float* s = src + static_cast<std::size_t>(sy) * sw_;
    int dx = 0;
    for (; dx < xmax_; dx++) out[dx] = s[xofs_[dx]] * alpha_[2 * dx] + s[xofs_[dx] + 1] * alpha_[2 * dx + 1];
    for (; dx < dw_; dx++) out[dx] = s[xofs_[dx]];
  };
  for (int dy = 0; dy < dh_; dy++) {
    const int want[2] = {std::clamp(yofs_[dy], 0, sh_ - 1), std::clamp(yofs_[dy] + 1, 0, sh_ - 1)};
    if (held[0] != want[0] && held[1] == want[0]) {  // moved down one row: reuse the lower as the upper
      std::swap(r[0], r[1]);
      std::swap(held[0], held[1]);
    }
    for (int k = 0; k < 2; k++)
      if (held[k] != want[k]) {
        if (k == 1 && want[1] == want[0]) {
          std::copy(r[0], r[0] + dw_, r[1]);
        } else {
          across(want[k], r[k]);
        }
        held[k] = want[k];
      }
    const float b0 = beta_[2 * dy], b1 = beta_[2 * dy + 1];
    float* d = dst + static_cast<std::size_t>(dy) * dw_;
    for (int dx = 0; dx < dw_; dx++) d[dx] = r[0][dx] * b0 + r[1][dx] * b1;
  }
}

}  // namespace dflow::image
