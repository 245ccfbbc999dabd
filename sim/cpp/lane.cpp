// The lane's streaming harness: the clock loop of sim.harness.RtlDatapath in C++.
// A batch of beats goes in, its results come out; o.ready follows the per-cycle bits
// the host draws (the same bits Amaranth's testbench draws), so both simulators run
// the same cycles.  Built by sim.verilator with the design's Vtop; called by ctypes.
#include <cstdint>
#include "Vtop.h"
#include "ports.h"

struct Lane {
    VerilatedContext ctx;
    Vtop* top;
    int64_t batches = 0;
    Lane() { top = new Vtop(&ctx); top->clk = 0; top->rst = 0; top->eval(); }
    ~Lane() { top->final(); delete top; }
    // the rising edge; the falling one is evaluated with the next cycle's inputs
    void tick() { top->clk = 1; top->eval(); top->clk = 0; }
};

extern "C" {
void* qpf_new() { return new Lane(); }
void qpf_free(void* h) { delete static_cast<Lane*>(h); }
int qpf_widths(int* w) { w[0] = IN_WORDS; w[1] = OUT_WORDS; w[2] = MEAS_WORDS; return 0; }

// Writes a loadable table's n entries (raw two's complement words), one a cycle, as
// RtlDatapath's testbench does (the idle cycle before it too, after a batch); returns
// 1 when the design has no table.
int qpf_table(void* h, const uint32_t* values, int64_t n) {
#if HAS_TABLE
    Lane& s = *static_cast<Lane*>(h);
    Vtop* t = s.top;
    if (s.batches++ > 0) {
        t->in_valid = 0; t->out_ready = 0; t->table_en = 0; t->eval(); s.tick();
    }
    t->in_valid = 0; t->out_ready = 0;
    for (int64_t i = 0; i < n; i++) {
        t->table_addr = i; t->table_data = values[i]; t->table_en = 1;
        t->eval(); s.tick();
    }
    t->table_en = 0; t->eval();
    return 0;
#else
    (void)h; (void)values; (void)n;
    return 1;
#endif
}

// Returns 0 when every result is in, 1 when `limit` cycles passed first, 2 when the
// host's ready bits ran out; `cycles` and `used` (ready bits consumed) are set either way.
int qpf_run(void* h, const uint32_t* meas, const uint32_t* in, int64_t beats, uint32_t* out,
            const uint8_t* ready, int64_t n_ready, int64_t limit, int64_t* cycles,
            int64_t* used) {
    Lane& s = *static_cast<Lane*>(h);
    Vtop* t = s.top;
    int64_t sent = 0, got = 0, c = 0, u = 0;
    if (s.batches++ > 0) {  // the testbench's idle cycle between two batches
        t->in_valid = 0; t->out_ready = 0; t->eval(); s.tick(); c++;  // (no negedge logic)
    }
    put(t->meas, meas, MEAS_WORDS);
    int rc = 0;
    while (got < beats) {
        if (c > limit) { rc = 1; break; }
        bool rdy = true;
        if (ready) {
            if (u >= n_ready) { rc = 2; break; }
            rdy = ready[u++] != 0;
        }
        t->out_ready = rdy;
        bool sending = sent < beats;
        t->in_valid = sending;
        if (sending) put(t->in_data, in + sent * IN_WORDS, IN_WORDS);
        t->eval();
        bool accepted = sending && t->in_ready;
        if (rdy && t->out_valid) get(t->out_data, out + (got++) * OUT_WORDS, OUT_WORDS);
        s.tick(); c++;
        if (accepted) sent++;
    }
    *cycles = c; *used = u;
    return rc;
}
}
