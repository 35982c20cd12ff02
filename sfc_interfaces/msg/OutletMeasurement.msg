# One sample of the slug flow crystallizer outlet, published by sfc_plant every sample time.
# header.stamp is the simulated time at which the sample was taken; header.frame_id is "sfc_outlet".

std_msgs/Header header

uint32 step                 # plant sample index k (0 = first published sample)
float64 t_pm_k              # process medium temperature of the slug leaving the tube [K]
float64 t_tm_k              # tempering medium temperature in the last finite volume [K]
float64 c_pm_kgkg           # solute concentration of the leaving slug [kg solute / kg solvent]
float64 d10_m               # number-based 10 % quantile of the reduced outlet population [m]
float64 d50_m               # number-based median of the reduced outlet population [m]
float64 d90_m               # number-based 90 % quantile of the reduced outlet population [m]
uint32 particle_count       # crystals in the population reduced to one real slug [-]

# Producer authentication (sfc_contract.loop_auth, docs/authority.md): the consumer verifies before use
string signer_id            # the producing node (at most 64 characters; '' = unsigned)
uint64 signer_sequence      # the producer's sequence number, strictly increasing
uint8[32] signer_tag        # HMAC-SHA256 under the producer's key over the canonical bytes
