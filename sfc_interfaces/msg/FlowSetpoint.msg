# Volume flow setpoints for the crystallizer (SI units: cubic metres per second).
# header.stamp is the simulated stamp of the outlet measurement (step) this setpoint answers.
# On /sfc/setpoint a command is signed (sfc_contract.authority, docs/authority.md): the plant applies
# it only from the controller it accepts, with a tag that verifies and a sequence number above the
# last one it accepted from that controller. On /sfc/plant/applied_setpoint the plant reports what it
# applied (held: true when it kept the previous setpoint for the step).

string SOURCE_MPC=mpc
string SOURCE_FALLBACK=fallback
string SOURCE_MANUAL=manual

std_msgs/Header header

uint32 step                 # plant sample index k this setpoint answers
float64 q_pm_m3s            # process medium (liquid feed) volume flow [m^3/s]
float64 q_air_m3s           # segmentation air volume flow at the inlet [m^3/s]
float64 q_tm_m3s            # tempering medium volume flow [m^3/s]
string source               # one of SOURCE_MPC, SOURCE_FALLBACK, SOURCE_MANUAL (at most 32 characters)

bool held                   # applied_setpoint: the plant held the previous setpoint for this step
                            # (a lockstep miss, a realtime step without a new setpoint); source is
                            # then the held setpoint's. Commands leave it false.
string controller_id        # the signer (at most 64 characters; '' = unsigned)
uint64 sequence             # the signer's sequence number, strictly increasing per controller_id
uint8[32] auth_tag          # HMAC-SHA256 under the deployment key (sfc_contract.authority.tag)

# /sfc/plant/applied_setpoint only: the plant's signature of its report (sfc_contract.loop_auth);
# the fields above then name the command being applied or held. Commands leave these empty.
string signer_id            # the plant ('' on commands)
uint64 signer_sequence      # the plant's sequence number
uint8[32] signer_tag        # HMAC-SHA256 under the plant's key
