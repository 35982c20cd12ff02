# An operator's request to change the plant's command_mode (docs/authority.md, "Manual override"):
# the only way to change it at run time. Signed with the operator key (sfc_contract.loop_auth,
# kind ModeRequest); the plant applies it only if the tag verifies for authority_operator, the
# sequence is above the last one it accepted from the operator, and the stamp is within
# MODE_REQUEST_MAX_AGE_S of the plant's wall clock. Sent by `sfc operator mode MODE --key FILE`.

string MODE_CONTROLLER=controller
string MODE_MANUAL=manual

std_msgs/Header header      # stamp: the operator's wall clock (UTC) when the request was signed
uint32 step                 # 0: a request is not tied to a plant step (inside the signature)
string mode                 # MODE_CONTROLLER or MODE_MANUAL
string signer_id            # the operator (the plant's authority_operator)
uint64 signer_sequence      # the operator's sequence number, strictly increasing
uint8[32] signer_tag        # HMAC-SHA256 under the operator key
