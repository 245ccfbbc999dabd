// Copying words between the harness's uint32 buffers and Verilator's port types
// (CData..QData for up to 64 bits, VlWide<N> above), whatever the port's width.
#pragma once
#include <cstdint>
#include "verilated.h"

template <typename T>
static inline void put(T& port, const uint32_t* w, int nw) {
    uint64_t v = w[0];
    if (nw > 1) v |= static_cast<uint64_t>(w[1]) << 32;
    port = static_cast<T>(v);
}
template <std::size_t N>
static inline void put(VlWide<N>& port, const uint32_t* w, int) {
    for (std::size_t i = 0; i < N; i++) port[i] = w[i];
}
template <typename T>
static inline void get(const T& port, uint32_t* w, int nw) {
    uint64_t v = port;
    w[0] = static_cast<uint32_t>(v);
    if (nw > 1) w[1] = static_cast<uint32_t>(v >> 32);
}
template <std::size_t N>
static inline void get(const VlWide<N>& port, uint32_t* w, int) {
    for (std::size_t i = 0; i < N; i++) w[i] = port[i];
}
