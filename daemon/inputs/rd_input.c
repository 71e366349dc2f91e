/* retargetd: the table of input adapters (rd_input.h), opened in this
 * order. A new input: its file (its rd_input_ops) and a line here. */
#include "rd_input.h"

#include <stddef.h>

extern const rd_input_ops rd_input_udp;     /* rd_in_udp.c: the UDP protocol */
extern const rd_input_ops rd_input_devices; /* devices/rd_in_devices.c: HID and USB sensors */

const rd_input_ops *const rd_inputs[] = {
    &rd_input_udp,
    &rd_input_devices,
    NULL,
};
