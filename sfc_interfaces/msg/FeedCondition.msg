# Measured inlet (feed) conditions of the crystallizer: the measured disturbance for the MPC.
# Published with transient-local durability so that late joiners receive the current feed.

std_msgs/Header header

uint32 step                 # plant sample index k this feed belongs to (inside the signature)

float64 w_cryst             # seed crystal mass fraction of the process medium feed [kg/kg]
float64 c_in_kgkg           # feed solute concentration [kg solute / kg solvent]
float64 t_pm_in_k           # process medium inlet temperature [K]
float64 t_tm_in_k           # tempering medium inlet temperature [K]

# Producer authentication (sfc_contract.loop_auth, docs/authority.md): the consumer verifies before use
string signer_id            # the producing node (at most 64 characters; '' = unsigned)
uint64 signer_sequence      # the producer's sequence number, strictly increasing
uint8[32] signer_tag        # HMAC-SHA256 under the producer's key over the canonical bytes
