#pragma once
// Parameter initialisers, as torch.nn.init defines them (fan computations included), drawing from
// our counter-based generator: the same seed gives the same weights on any thread count. They
// match PyTorch's distributions, not its exact numbers (its generator is another one).
#include "tensor/random.h"

namespace vigt::nn::init {

// fan_in, fan_out of a weight: dim 1 and dim 0 times the receptive field (dims 2..), as
// torch.nn.init._calculate_fan_in_and_fan_out.
std::pair<int64_t, int64_t> fans(const Tensor& w);

void zeros_(const Tensor& t);
void ones_(const Tensor& t);
void constant_(const Tensor& t, double value);
void normal_(const Tensor& t, double mean, double stddev, Generator& gen);
void uniform_(const Tensor& t, double low, double high, Generator& gen);
// N(mean, std) restricted to [a, b] (absolute bounds, as torch.nn.init.trunc_normal_), by inverting the CDF.
void trunc_normal_(const Tensor& t, double mean, double stddev, double a, double b, Generator& gen);
// U(-g*sqrt(6/(fan_in+fan_out)), +...)
void xavier_uniform_(const Tensor& w, Generator& gen, double gain = 1.0);
// PyTorch's default for Linear and Conv weights: kaiming_uniform_(a = sqrt(5)) = U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
void kaiming_uniform_default_(const Tensor& w, Generator& gen);
// PyTorch's default for Linear and Conv biases: U(-1/sqrt(fan_in), 1/sqrt(fan_in)) with the weight's fan_in.
void bias_default_(const Tensor& bias, int64_t fan_in, Generator& gen);

}  // namespace vigt::nn::init
