# The NARX regressor state assembled by sfc_estimator from measurements and applied inputs.
# Histories are row-major, newest sample first: y_history[i*len(output_names)+j] is output j at
# step (step - i); u_history[i*len(input_names)+j] is input j applied during step (step - i).

std_msgs/Header header

uint32 step                 # plant sample index k of the newest measurement in the history
uint8 lag                   # number of past samples held (4 at 50 s)
string[] output_names       # e.g. t_pm_k, t_tm_k, c_pm_kgkg, d10_m, d50_m, d90_m
string[] input_names        # e.g. q_pm_m3s, q_tm_m3s, q_air_m3s, w_cryst
float64[] y_history         # lag x len(output_names), SI units as named
float64[] u_history         # lag x len(input_names), SI units as named
float64 w_cryst             # current measured feed crystal mass fraction [kg/kg]
bool valid                  # true only if the history is full and every sample passed validation
string reason               # why the state is not valid (empty when valid)

# Producer authentication (sfc_contract.loop_auth, docs/authority.md): the consumer verifies before use
string signer_id            # the producing node (at most 64 characters; '' = unsigned)
uint64 signer_sequence      # the producer's sequence number, strictly increasing
uint8[32] signer_tag        # HMAC-SHA256 under the producer's key over the canonical bytes
