# The spikes of one SNN layer over one classification window.
# Encoding: spikes_packed holds step_count*neuron_count bits, step-major
# (bit index = step*neuron_count + neuron), packed little-endian within each byte
# (numpy.packbits(bits, bitorder="little")); the last byte is zero-padded.
# header.stamp is the window end (the MCAP log_time carries the same instant).
std_msgs/Header header
string layer              # "input" or "hidden"
uint64 window_start_ns    # ns, first instant the window covers
uint64 window_end_ns      # ns, end of the window (exclusive)
uint64 step_ns            # ns, length of one SNN time step
uint32 step_count         # SNN time steps in the window
uint32 neuron_count       # neurons in the layer
uint32 spike_count        # total spikes in the window (bits set)
uint8[] spikes_packed     # bit-packed raster, see above
