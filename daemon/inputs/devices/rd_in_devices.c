/* retargetd: the sensor devices' input adapter — the device manager
 * (rd_device.h: [devices], [device NAME], hidraw and libusb backends) as
 * one entry of the table of inputs. Its streams are local streams
 * (rd_stream_local*). */
#include <stdlib.h>

#include "rd_device.h"
#include "rd_input.h"
#include "rd_stream.h"

typedef struct in_devices {
	rd_daemon *d;
	int open;
	rd_devices m;
	rd_devspecs next; /* prepared for a reload */
	int have_next;
} in_devices;

static int dev_open(void *self, rd_daemon *d, const rd_config *cfg, rt_err *err)
{
	in_devices *in = self;
	in->d = d;
	/* the devices are enumerated (and opened) here: READY=1 follows
	 * once every adapter is open */
	rd_devspecs ds;
	int rc = rd_devices_prepare(&ds, &cfg->devices, err);
	if (rc)
		return rc == RT_ERR_NOMEM ? rc : RT_ERR_PARSE;
	rd_devsink sink;
	rd_devices_daemon_sink(&sink, d);
	if ((rc = rd_devices_init(&in->m, &d->loop, &sink, &ds, err)))
		return rc;
	in->open = 1;
	return 0;
}

static void dev_close(void *self)
{
	in_devices *in = self;
	if (in->have_next)
		rd_devspecs_free(&in->next);
	if (in->open)
		rd_devices_free(&in->m);
	in->open = in->have_next = 0;
}

static int dev_prepare(void *self, const rd_config *cfg, rt_err *err)
{
	in_devices *in = self;
	if (in->have_next)
		rd_devspecs_free(&in->next);
	in->have_next = 0;
	int rc = rd_devices_prepare(&in->next, &cfg->devices, err);
	if (rc)
		return rc;
	in->have_next = 1;
	return 0;
}

static void dev_reload(void *self, const rd_config *cfg)
{
	in_devices *in = self;
	(void)cfg; /* prepared by dev_prepare */
	if (!in->have_next)
		return;
	in->have_next = 0;
	rd_devices_apply(&in->m, &in->next);
}

static void dev_tick(void *self, int64_t now)
{
	in_devices *in = self;
	rd_devices_tick(&in->m, now);
}

static void dev_report(void *self, FILE *f, int part, int counters)
{
	in_devices *in = self;
	if (part != RD_REPORT_TAIL)
		return;
	char *t = rd_devices_text(&in->m, counters);
	if (t)
		fputs(t, f);
	free(t);
}

const rd_input_ops rd_input_devices = {
    .name = "devices",
    .size = sizeof(in_devices),
    .open = dev_open,
    .close = dev_close,
    .prepare = dev_prepare,
    .reload = dev_reload,
    .tick = dev_tick,
    .report = dev_report,
};
