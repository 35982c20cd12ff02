# What the multi-stage MPC did at one control step.

std_msgs/Header header

uint32 step                 # plant sample index k the solve answered
string model_kind           # nn, cqr or bll
bool success                # the solver converged and the plan was applied
bool fallback               # the published setpoint is a fallback (see fallback_reason)
string status               # solver return status (e.g. Solve_Succeeded)
string solver_used          # which solver answered: sqp (the condensed SQP), ipopt (also as its fallback); '' = none ran
string fallback_reason      # why a fallback was published (empty otherwise)
float64 solve_time_s        # wall-clock time of the solve [s]
uint32 iterations           # solver iterations
float64 cost                # optimal objective value of the NLP [-]
float64 stage_cost          # economic stage cost of the applied input and current state [-]
uint32 n_scenarios          # number of scenarios (1 for nn, 3 for cqr and bll)
uint32 horizon              # prediction horizon in samples
float64[] predicted_d90_m   # n_scenarios x horizon, row-major: predicted d90 per scenario [m]
float64 d90_max_m           # the (soft) upper bound on d90 [m]
float64 backoff_m           # d90_max_m minus the largest first-step predicted d90 over scenarios [m]
float64 q_pm_m3s            # applied process medium flow [m^3/s]
float64 q_air_m3s           # applied air flow [m^3/s]
float64 q_tm_m3s            # applied tempering medium flow [m^3/s]

# Producer authentication (sfc_contract.loop_auth, docs/authority.md): the consumer verifies before use
string signer_id            # the producing node (at most 64 characters; '' = unsigned)
uint64 signer_sequence      # the producer's sequence number, strictly increasing
uint8[32] signer_tag        # HMAC-SHA256 under the producer's key over the canonical bytes
