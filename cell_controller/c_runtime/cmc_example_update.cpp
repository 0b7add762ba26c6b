// cmc_example_update.cpp: the C runtime in a C++ control loop, shaped like a ros2_control
// controller's update(): read the state interfaces, decide, write the effort commands.
// Build: g++ -std=c++17 -I. cmc_example_update.cpp cmc_runtime.c cmc_tables_<robot>.c
// (compile the .c files with gcc -std=c99, or as C via -x c), define CMC_EXAMPLE_TABLES to
// the tables' name, e.g. -DCMC_EXAMPLE_TABLES=cmc_tables_pendulum -DCMC_EXAMPLE_HEADER=...
#include <array>
#include <cstdint>
#include <cstdio>

#include CMC_EXAMPLE_HEADER          // e.g. "cmc_tables_pendulum.h"

namespace {

class CellMappingController {
public:
    explicit CellMappingController(const cmc_tables &tables) {
        cmc_init(&ctrl_, &tables, CMC_DEVIATION_CELLS);
        cmc_guard_init(&guard_, 50'000'000);   // a state older than 50 ms is stale
    }
    bool set_target(const double *target) { return cmc_set_target(&ctrl_, target) == CMC_TARGET_ACCEPTED; }

    // One period: state in (q then q-dot, as read from the hardware), effort out. Returns
    // false when the cell controller is done or lost: fine motion takes over.
    bool update(std::int64_t stamp_ns, std::int64_t now_ns, const double *state, double *effort) {
        cmc_decision decision;
        const cmc_step_outcome outcome = cmc_step(&ctrl_, &guard_, stamp_ns, now_ns, state,
                                                  effort, &decision);
        if (outcome != CMC_STEP_DECIDED)
            return true;                  // zero effort written; decide at the next state
        return decision.input_index != CMC_INPUT_NONE;
    }

private:
    cmc_controller ctrl_{};
    cmc_guard guard_{};
};

}  // namespace

// A read-decide-write loop over states given on stdin: "stamp_ns q... qd..." per line;
// the first line is the target. Prints the effort for each state.
int main() {
    const cmc_tables &tables = CMC_EXAMPLE_TABLES;
    CellMappingController controller(tables);
    std::array<double, CMC_MAX_DIMS> state{};
    std::array<double, CMC_MAX_JOINTS> effort{};
    long long stamp_ns = 0;
    bool have_target = false;
    while (std::scanf("%lld", &stamp_ns) == 1) {
        for (int i = 0; i < tables.n_dims; ++i)
            if (std::scanf("%lf", &state[i]) != 1) return 2;
        if (!have_target) {
            have_target = controller.set_target(state.data());
            std::printf("target %s\n", have_target ? "accepted" : "refused");
            if (!have_target) return 1;
            continue;
        }
        const bool gross = controller.update(stamp_ns, stamp_ns, state.data(), effort.data());
        for (int j = 0; j < tables.n_joints; ++j)
            std::printf("%s%.17g", j ? " " : "", effort[j]);
        std::printf("%s\n", gross ? "" : " handover");
    }
    return 0;
}
