// The frame preparation of the preprocessing contract (docs/deploy.md), bit for bit OpenCV's:
// COLOR_YUV2RGB_YUYV, INTER_AREA on 8-bit RGB (shrinking), INTER_LINEAR on float (growing).
#pragma once

#include <cstdint>
#include <vector>

namespace dflow::image {

// YUYV 4:2:2 (Y0 U Y1 V per pixel pair) -> packed RGB, BT.601 video range in OpenCV's fixed point.
void yuyv_to_rgb(const std::uint8_t* src, int width, int height, std::uint8_t* rgb);
void bgr_to_rgb(const std::uint8_t* src, int width, int height, std::uint8_t* rgb);

// OpenCV's INTER_AREA for packed 8-bit RGB, shrinking or equal sizes only.
class AreaResize {
 public:
  AreaResize(int src_width, int src_height, int dst_width, int dst_height);
  void operator()(const std::uint8_t* src, std::uint8_t* dst) const;
  int src_width() const { return sw_; }
  int src_height() const { return sh_; }

 private:
  struct Tap {
    int dst, src;
    float alpha;
  };
  int sw_, sh_, dw_, dh_;
  int kx_ = 0, ky_ = 0;  // integer scales: OpenCV's fast path; 0: the general one
  std::vector<Tap> xtab_, ytab_;
  mutable std::vector<float> buf_, sum_;
};

// OpenCV's INTER_LINEAR for one float channel.
class LinearResize {
 public:
  LinearResize(int src_width, int src_height, int dst_width, int dst_height);
  void operator()(const float* src, float* dst) const;

 private:
  int sw_, sh_, dw_, dh_;
  std::vector<int> xofs_, yofs_;
  std::vector<float> alpha_, beta_;
  int xmax_;
  mutable std::vector<float> rows_;
};

}  // namespace dflow::image
