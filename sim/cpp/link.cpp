// The engine's byte-stream harness: the clock loop of sim.transport.SimTransport's
// testbench in C++, cycle for cycle.  A cycle's inputs are set and its outputs taken
// before its clock edge; a call runs [edge, bookkeeping, the next cycle's inputs and
// outputs] per cycle, as Amaranth's simulator does per step.  Request bytes go into rx
// (after `quiet` idle cycles), response bytes are taken from tx (always ready).
// Built by sim.verilator with the design's Vtop; called by ctypes.
#include <cstdint>
#include "Vtop.h"
#include "ports.h"

struct Link {
    VerilatedContext ctx;
    Vtop* top;
    bool started = false, taken = false, byte = false;
    Link() { top = new Vtop(&ctx); top->clk = 0; top->rst = 0; top->tx_ready = 1; top->eval(); }
    ~Link() { top->final(); delete top; }
    // the inputs of a cycle from the queue, then its outputs (a response byte into `in`)
    void sample(const uint8_t* out, int64_t n_out, int64_t sent, int64_t quiet, uint8_t* in,
                int64_t* got) {
        bool sending = sent < n_out && quiet == 0;
        top->rx_valid = sending;
        if (sending) top->rx_data = out[sent];
        top->eval();
        taken = sending && top->rx_ready;
        byte = top->tx_valid;
        if (byte) in[(*got)++] = top->tx_data;
    }
};

extern "C" {
void* qpf_new() { return new Link(); }
void qpf_free(void* h) { delete static_cast<Link*>(h); }
int qpf_widths(int* w) { w[0] = 1; w[1] = 1; w[2] = 0; return 0; }

// Run until `want` bytes came back, or `idle_limit` cycles passed without one after
// the last request byte went into rx, or `max_cycles` cycles.  `sent`, `quiet`,
// `got` and `cycles` are updated in place (the host keeps the queue and removes the
// bytes sent; `in` has room for `want` bytes and one more).
void qpf_link(void* h, const uint8_t* out, int64_t n_out, int64_t* sent, int64_t* quiet,
              uint8_t* in, int64_t want, int64_t* got, int64_t idle_limit, int64_t max_cycles,
              int64_t* cycles) {
    Link& s = *static_cast<Link*>(h);
    Vtop* t = s.top;
    int64_t idle = 0, c = 0;
    if (!s.started && *got < want && idle_limit > 0 && max_cycles > 0) {
        s.started = true;  // the first cycle's inputs, when the first cycle runs
        s.sample(out, n_out, *sent, *quiet, in, got);
    }
    while (*got < want && idle < idle_limit && c < max_cycles) {
        int64_t before = *got;
        t->clk = 1; t->eval(); t->clk = 0; t->eval();
        c++;
        if (*quiet) (*quiet)--;
        if (s.taken) (*sent)++;
        s.sample(out, n_out, *sent, *quiet, in, got);
        idle = (*got > before || *sent < n_out) ? 0 : idle + 1;
    }
    *cycles += c;
}
}
