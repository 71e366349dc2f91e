/* retargetd: the sensor-device manager (see rd_device.h for the design:
 * threads, states, scans). */
#include "rd_device.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <unistd.h>

#include "rd_stream.h"
#include "rt_bvh.h"
#include "rt_solver.h" /* rt_now_ns */

/* ------------------------------------------------------ loading sections */

void rd_devspecs_free(rd_devspecs *s)
{
	for (int i = 0; i < s->n; i++)
		free(s->spec[i]);
	s->n = 0;
}

int rd_devices_prepare(rd_devspecs *out, const rd_devices_cfg *c, rt_err *err)
{
	memset(out, 0, sizeof *out);
	out->enabled = c->enabled;
	out->rescan_ms = c->rescan_ms;
	int rc = 0;
	for (int i = 0; i < c->ndevices && !rc; i++) {
		const rd_device_def *d = &c->dev[i];
		rd_devspec *s = calloc(1, sizeof *s);
		if (!s) {
			rc = rt_err_set(err, RT_ERR_NOMEM, "out of memory");
			break;
		}
		out->spec[out->n++] = s;
		s->def = *d;
		rt_err e;
		double mpu = rd_units_metres(d->units);
		if (!(mpu > 0)) {
			rc = rt_err_set(err, RT_ERR_PARSE, "[device %s]: no units", d->name);
		} else if (rt_bvh_load_skeleton(d->skeleton, &s->wearer, &e)) {
			rc = rt_err_set(err, RT_ERR_PARSE, "[device %s] skeleton: %s", d->name,
			                e.msg);
		} else if (rt_suit_layout(&s->suit, &s->wearer, d->nodes[0] ? d->nodes : "default",
		                          &e)) {
			rc = rt_err_set(err, RT_ERR_PARSE, "[device %s] nodes: %s", d->name, e.msg);
		} else if (s->suit.nnodes > RT_HID_MAX_NODES) {
			rc = rt_err_set(err, RT_ERR_PARSE,
			                "[device %s] nodes: %d nodes (node ids are 0..63)", d->name,
			                s->suit.nnodes);
		} else if (d->anchors[0] && rt_suit_anchors(&s->suit, d->anchors, 1.0 / mpu, &e)) {
			rc = rt_err_set(err, RT_ERR_PARSE, "[device %s] anchors: %s", d->name,
			                e.msg);
		}
		if (rc)
			break;
		s->units_per_mm = 0.001 / mpu;
		/* anchors are given Y up (as the devices' positions); the stream
		 * takes them in the wearer's axes: Y up (x, y, z) is Z up
		 * (x, -z, y) */
		if (d->up_z)
			for (int k = 0; k < s->suit.nanchors; k++) {
				double *a = s->suit.anchor[k], y = a[1], z = a[2];
				a[1] = -z;
				a[2] = y;
			}
	}
	if (rc)
		rd_devspecs_free(out);
	return rc;
}

/* ------------------------------------------------------------ helpers */

/* Copy src into dst[cap], cut if it must be. */
static void scopy(char *dst, size_t cap, const char *src)
{
	size_t n = strnlen(src, cap - 1);
	memcpy(dst, src, n);
	dst[n] = 0;
}

rd_dev *rd_devices_each(rd_devices *m, int *i)
{
	while (*i < m->ndev + m->nzombie) {
		int k = (*i)++;
		rd_dev *d = k < m->ndev ? m->dev[k] : m->zombie[k - m->ndev];
		if (d)
			return d;
	}
	return NULL;
}

int rd_devices_wants(const rd_devices *m, uint16_t vid, uint16_t pid)
{
	for (int i = 0; i < m->ndev; i++)
		if (m->dev[i]->spec->def.vid == vid && m->dev[i]->spec->def.pid == pid)
			return 1;
	return 0;
}

const char *rd_dev_describe(const rd_dev *dev, char *buf, size_t cap)
{
	snprintf(buf, cap, "%04x:%04x, serial %.64s, %.200s", dev->vid, dev->pid,
	         dev->serial[0] ? dev->serial : "(none)", dev->path[0] ? dev->path : "?");
	return buf;
}

static const char *dev_name(const rd_dev *dev)
{
	return dev->spec->def.name;
}

static rd_devmark *mark_find(rd_devices *m, const char *id)
{
	for (int i = 0; i < RD_DEV_MARKS; i++)
		if (m->mark[i].used && !strcmp(m->mark[i].id, id))
			return &m->mark[i];
	return NULL;
}

static rd_devmark *mark_add(rd_devices *m, const rd_found *f, int banned, const char *what)
{
	rd_devmark *k = mark_find(m, f->id);
	for (int i = 0; i < RD_DEV_MARKS && !k; i++)
		if (!m->mark[i].used)
			k = &m->mark[i];
	for (int i = 0; i < RD_DEV_MARKS && !k; i++)
		if (!m->mark[i].banned)
			k = &m->mark[i]; /* full: forget a failure before a ban */
	if (!k)
		k = &m->mark[0];
	memset(k, 0, sizeof *k);
	k->used = k->seen = 1;
	k->banned = banned;
	scopy(k->id, sizeof k->id, f->id);
	scopy(k->path, sizeof k->path, f->path);
	scopy(k->what, sizeof k->what, what);
	return k;
}

static uint64_t new_session(void)
{
	uint64_t s = 0;
	if (getrandom(&s, sizeof s, GRND_NONBLOCK) != (ssize_t)sizeof s)
		s = (uint64_t)rt_now_ns() * 0x9E3779B97F4A7C15ull;
	return s ? s : 1;
}

static void reset_input(rd_dev *dev)
{
	dev->ident_state = 0;
	memset(&dev->ident, 0, sizeof dev->ident);
	dev->have_seq = dev->have_time = 0;
	dev->off_n = dev->off_have_prev = 0;
	dev->off_prev = dev->off_cur = INT64_MAX;
	dev->pos_open = 0;
	dev->pos_have = 0;
	dev->warned_unmapped = 0;
	dev->bad_run = dev->bad_in_window = dev->window_pos = 0;
	memset(dev->window, 0, sizeof dev->window);
	dev->last_bad[0] = 0;
	dev->close_reason[0] = 0;
}

/* ------------------------------------------------------------ states */

static void close_dev(rd_devices *m, rd_dev *dev, const char *reason)
{
	if (dev->state != RD_DEV_OPEN)
		return;
	dev->state = RD_DEV_CLOSING;
	scopy(dev->close_reason, sizeof dev->close_reason, reason);
	dev->closed_ns = rt_now_ns();
	dev->c.disconnects++;
	dev->pos_open = 0;
	if (dev->stream) {
		m->sink.gone(m->sink.ctx, dev->stream);
		dev->stream = NULL;
	}
	dev->be->close(m, dev); /* may call rd_dev_closed at once */
}

void rd_dev_closed(rd_devices *m, rd_dev *dev)
{
	dev->state = RD_DEV_IDLE;
	dev->be = NULL;
	dev->bdata = NULL;
	m->scan_pending = 1; /* it may be back already, or another one waiting */
	if (!dev->removed)
		return;
	for (int i = 0; i < m->nzombie; i++)
		if (m->zombie[i] == dev) {
			m->zombie[i] = m->zombie[--m->nzombie];
			break;
		}
	free(dev->spec);
	free(dev);
}

void rd_dev_lost(rd_devices *m, rd_dev *dev, const char *why)
{
	if (dev->state != RD_DEV_OPEN)
		return;
	char desc[400];
	rd_log(RD_LOG_NOTICE, "device %s (%s): disconnected (%s); stream %s keeps its subscribers",
	       dev_name(dev), rd_dev_describe(dev, desc, sizeof desc), why,
	       rd_device_stream(&dev->spec->def));
	close_dev(m, dev, why);
}

static void open_dev(rd_devices *m, rd_dev *dev, const rd_found *f, rd_devmark *mk)
{
	char desc[400];
	rt_err e;
	dev->vid = f->vid;
	dev->pid = f->pid;
	scopy(dev->serial, sizeof dev->serial, f->serial);
	scopy(dev->path, sizeof dev->path, f->path);
	scopy(dev->id, sizeof dev->id, f->id);
	reset_input(dev);
	dev->be = f->be;
	dev->state = RD_DEV_OPEN;
	if (f->be->open(m, dev, f, &e)) {
		dev->state = RD_DEV_IDLE;
		dev->be = NULL;
		dev->c.open_failures++;
		if (!mk) {
			mark_add(m, f, 0, e.msg);
			rd_log(RD_LOG_WARNING, "device %s (%s): cannot open it: %s", dev_name(dev),
			       rd_dev_describe(dev, desc, sizeof desc), e.msg);
		}
		return;
	}
	if (mk)
		mk->used = 0; /* it opened: forget the earlier failure */
	dev->session = new_session();
	dev->since_ns = rt_now_ns();
	dev->last_report_ns = 0;
	dev->c.connects++;
	dev->stream = m->sink.open(m->sink.ctx, dev->spec, dev->session, &e);
	if (!dev->stream) {
		if (!mk)
			rd_log(RD_LOG_ERR, "device %s (%s): its stream was refused: %s; closing it",
			       dev_name(dev), rd_dev_describe(dev, desc, sizeof desc), e.msg);
		mark_add(m, f, 0, e.msg);
		close_dev(m, dev, "stream refused");
		return;
	}
	rd_log(RD_LOG_NOTICE, "device %s (%s): connected through %s: stream %s, session %016llx",
	       dev_name(dev), rd_dev_describe(dev, desc, sizeof desc), f->be->name,
	       rd_device_stream(&dev->spec->def), (unsigned long long)dev->session);
}

void rd_devices_found(rd_devices *m, const rd_found *f)
{
	rd_devmark *mk = mark_find(m, f->id);
	if (mk) {
		mk->seen = 1;
		if (mk->banned)
			return;
	}
	rd_dev *d;
	for (int i = 0; (d = rd_devices_each(m, &i));)
		if (d->state != RD_DEV_IDLE && !strcmp(d->id, f->id))
			return; /* the one a section has */
	rd_dev *cand = NULL, *busy = NULL;
	for (int i = 0; i < m->ndev && !cand; i++) {
		rd_dev *dev = m->dev[i];
		const rd_device_def *def = &dev->spec->def;
		if (def->vid != f->vid || def->pid != f->pid)
			continue;
		if (def->serial[0] && strcmp(def->serial, f->serial))
			continue;
		if (dev->state == RD_DEV_IDLE)
			cand = dev;
		else
			busy = dev;
	}
	if (cand) {
		open_dev(m, cand, f, mk);
	} else if (busy && !mk) {
		mark_add(m, f, 0, "another device of that section is connected");
		rd_log(RD_LOG_NOTICE,
		       "device %s: another matching device (%04x:%04x, serial %s, %s) ignored: one "
		       "device per section (serial = tells them apart)",
		       dev_name(busy), f->vid, f->pid, f->serial[0] ? f->serial : "(none)",
		       f->path);
	}
}

/* ------------------------------------------------------------- scans */

static void scan(rd_devices *m)
{
	m->scan_pending = 0;
	m->scans++;
	for (int i = 0; i < RD_DEV_MARKS; i++)
		m->mark[i].seen = 0;
	for (int k = 0; k < m->nbe; k++)
		m->be[k]->scan(m);
	for (int i = 0; i < RD_DEV_MARKS; i++) {
		rd_devmark *k = &m->mark[i];
		if (!k->used || k->seen)
			continue;
		if (k->banned)
			rd_log(RD_LOG_NOTICE,
			       "device at %s unplugged: it was dropped (%s); it is used again when "
			       "plugged in",
			       k->path, k->what);
		k->used = 0;
	}
	m->next_scan_ns = rt_now_ns() + (int64_t)m->rescan_ms * 1000000;
}

void rd_devices_run_pending(rd_devices *m)
{
	if (m->scan_pending && m->started)
		scan(m);
}

void rd_devices_tick(rd_devices *m, int64_t now)
{
	if (!m->started)
		return;
	if (now >= m->next_scan_ns) {
		/* the fallback: no hot-plug events without udevd (a container,
		 * a VM booted without it) or without a monitor. Not when there
		 * is nothing to look for: every section has its device and none
		 * is banned (a scan enumerates, which costs the loop some time) */
		int idle = 0, banned = 0;
		for (int i = 0; i < m->ndev; i++)
			idle += m->dev[i]->state == RD_DEV_IDLE;
		for (int i = 0; i < RD_DEV_MARKS; i++)
			banned += m->mark[i].used && m->mark[i].banned;
		if ((idle || banned) && (!m->hotplug || access("/run/udev/control", F_OK)))
			m->scan_pending = 1;
		else
			m->next_scan_ns = now + (int64_t)m->rescan_ms * 1000000;
	}
	for (int k = 0; k < m->nbe; k++)
		if (m->be[k]->tick)
			m->be[k]->tick(m, now);
	rd_devices_run_pending(m);
}

static void start_backends(rd_devices *m)
{
	if (m->started || !m->loop || !m->enabled || !m->ndev)
		return;
	m->started = 1;
	rt_err e;
	if (rd_backend_hidraw.start(m, &e) == 0) {
		m->hid_on = 1;
		m->be[m->nbe++] = &rd_backend_hidraw;
	} else {
		scopy(m->hid_off_why, sizeof m->hid_off_why, e.msg);
		rd_log(RD_LOG_WARNING, "devices: hidraw off: %s", e.msg);
	}
	if (rd_backend_usb.start(m, &e) == 0) {
		m->usb_on = 1;
		m->be[m->nbe++] = &rd_backend_usb;
	} else {
		scopy(m->usb_off_why, sizeof m->usb_off_why, e.msg);
		rd_log(RD_LOG_NOTICE, "devices: vendor-class USB off: %s", e.msg);
	}
	rd_log(RD_LOG_INFO, "devices: %d configured; hidraw %s, usb %s; hot-plug %s", m->ndev,
	       m->hid_on ? "on" : "off", m->usb_on ? "on" : "off",
	       m->hotplug ? "by udev events" : "by rescanning");
	m->scan_pending = 1;
}

int rd_devices_init(rd_devices *m, struct rd_loop *loop, const rd_devsink *sink, rd_devspecs *specs,
                    rt_err *err)
{
	memset(m, 0, sizeof *m);
	m->loop = loop;
	m->sink = *sink;
	rd_ratelimit rl = RD_RATELIMIT_INIT(20, 10000);
	m->rl = rl;
	m->enabled = specs->enabled;
	m->rescan_ms = specs->rescan_ms > 0 ? specs->rescan_ms : 1000;
	for (int i = 0; i < specs->n; i++) {
		rd_dev *dev = calloc(1, sizeof *dev);
		if (!dev) {
			rd_devspecs_free(specs);
			rd_devices_free(m);
			return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
		}
		dev->spec = specs->spec[i];
		specs->spec[i] = NULL;
		m->dev[m->ndev++] = dev;
	}
	specs->n = 0;
	if (m->ndev && !m->enabled)
		rd_log(RD_LOG_NOTICE, "devices: %d configured, but [devices] enabled = no",
		       m->ndev);
	start_backends(m);
	rd_devices_run_pending(m);
	return 0;
}

static int same_spec(const rd_devspec *a, const rd_devspec *b)
{
	return !memcmp(&a->def, &b->def, sizeof a->def) &&
	       !memcmp(&a->wearer, &b->wearer, sizeof a->wearer) &&
	       !memcmp(&a->suit, &b->suit, sizeof a->suit);
}

void rd_devices_apply(rd_devices *m, rd_devspecs *specs)
{
	rd_dev *old[RD_MAX_DEVICES];
	int nold = m->ndev, kept[RD_MAX_DEVICES] = {0};
	memcpy(old, m->dev, sizeof old);
	m->ndev = 0;
	int added = 0, removed = 0;
	for (int i = 0; i < specs->n; i++) {
		rd_devspec *s = specs->spec[i];
		specs->spec[i] = NULL;
		rd_dev *dev = NULL;
		for (int k = 0; k < nold && !dev; k++)
			if (!kept[k] && !strcmp(old[k]->spec->def.name, s->def.name) &&
			    same_spec(old[k]->spec, s)) {
				dev = old[k];
				kept[k] = 1;
				free(s);
			}
		if (!dev) {
			dev = calloc(1, sizeof *dev);
			if (!dev) {
				rd_log(RD_LOG_ERR, "SIGHUP: [device %s]: out of memory; left out",
				       s->def.name);
				free(s);
				continue;
			}
			dev->spec = s;
			added++;
		}
		m->dev[m->ndev++] = dev;
	}
	specs->n = 0;
	for (int k = 0; k < nold; k++) {
		if (kept[k])
			continue;
		rd_dev *dv = old[k];
		removed++;
		dv->removed = 1;
		if (dv->state == RD_DEV_IDLE) {
			free(dv->spec);
			free(dv);
			continue;
		}
		if (m->nzombie < RD_MAX_DEVICES)
			m->zombie[m->nzombie++] = dv;
		else
			rd_log(RD_LOG_ERR, "SIGHUP: too many devices still closing");
		if (dv->state == RD_DEV_OPEN) {
			rd_log(RD_LOG_NOTICE,
			       "device %s: its section changed or went away (SIGHUP): "
			       "closing it",
			       dv->spec->def.name);
			close_dev(m, dv, "its section changed (SIGHUP)");
		}
	}
	if (specs->enabled != m->enabled)
		rd_log(RD_LOG_WARNING,
		       "SIGHUP: [devices] enabled takes effect at the next start "
		       "(still %s)",
		       m->enabled ? "yes" : "no");
	m->rescan_ms = specs->rescan_ms > 0 ? specs->rescan_ms : m->rescan_ms;
	if (added || removed)
		rd_log(RD_LOG_INFO, "SIGHUP: devices: %d sections; %d new or changed, %d closed",
		       m->ndev, added, removed);
	start_backends(m);
	m->scan_pending = 1;
	rd_devices_run_pending(m);
}

void rd_devices_free(rd_devices *m)
{
	rd_dev *d;
	for (int i = 0; (d = rd_devices_each(m, &i));)
		if (d->state == RD_DEV_OPEN && d->stream) {
			m->sink.gone(m->sink.ctx, d->stream);
			d->stream = NULL;
		}
	while (m->nbe > 0) {
		const rd_dev_backend *be = m->be[--m->nbe];
		if (be->stop)
			be->stop(m);
	}
	m->started = m->hid_on = m->usb_on = 0;
	while (m->nzombie) {
		rd_dev *z = m->zombie[--m->nzombie];
		free(z->spec);
		free(z);
	}
	for (int i = 0; i < m->ndev; i++) {
		free(m->dev[i]->spec);
		free(m->dev[i]);
	}
	m->ndev = 0;
}

/* ------------------------------------------------------------- input */

/* The garbage rule over one more report; 1: drop the device. */
static int garbage(rd_dev *dev, int bad)
{
	dev->bad_run = bad ? dev->bad_run + 1 : 0;
	int w = dev->window_pos;
	uint64_t bit = 1ull << (w % 64), *word = &dev->window[w / 64];
	if (*word & bit)
		dev->bad_in_window--;
	if (bad) {
		*word |= bit;
		dev->bad_in_window++;
	} else {
		*word &= ~bit;
	}
	dev->window_pos = (w + 1) % RD_DEV_BAD_WINDOW;
	return dev->bad_run >= RD_DEV_BAD_RUN || dev->bad_in_window >= RD_DEV_BAD_WINDOW_MAX;
}

static void ban(rd_devices *m, rd_dev *dev)
{
	char desc[400], rule[120];
	if (dev->bad_run >= RD_DEV_BAD_RUN)
		snprintf(rule, sizeof rule, "%d malformed reports in a row", dev->bad_run);
	else
		snprintf(rule, sizeof rule, "%d of its last %d reports malformed",
		         dev->bad_in_window, RD_DEV_BAD_WINDOW);
	rd_log(RD_LOG_WARNING,
	       "device %s (%s): dropped: %s (the last: %s); ignored until it is unplugged and "
	       "plugged in again",
	       dev_name(dev), rd_dev_describe(dev, desc, sizeof desc), rule, dev->last_bad);
	rd_found f;
	memset(&f, 0, sizeof f);
	scopy(f.id, sizeof f.id, dev->id);
	scopy(f.path, sizeof f.path, dev->path);
	char what[256];
	snprintf(what, sizeof what, "%.60s; the last: %.120s", rule, dev->last_bad);
	mark_add(m, &f, 1, what);
	dev->c.banned++;
	close_dev(m, dev, what);
}

static void unmapped(rd_devices *m, rd_dev *dev, const char *what, unsigned id)
{
	dev->c.unmapped++;
	if (dev->warned_unmapped)
		return;
	dev->warned_unmapped = 1;
	rd_log_rl(&m->rl, RD_LOG_WARNING,
	          "device %s: %s %u is not in its configuration (%d nodes, %d anchors): its "
	          "measurements are skipped (nodes =, anchors =)",
	          dev_name(dev), what, id, dev->spec->suit.nnodes, dev->spec->suit.nanchors);
}

/* The device's 16-bit sequence as a stream sequence. USB neither reorders
 * nor duplicates, so a step back is a device that restarted counting: it
 * goes forward by one, or the stream would drop its frames as late. */
static uint64_t unwrap_seq(rd_dev *dev, uint16_t s)
{
	if (!dev->have_seq) {
		dev->have_seq = 1;
		dev->seq64 = (uint64_t)s + 65536;
	} else {
		int16_t delta = (int16_t)(uint16_t)(s - dev->last_seq16);
		dev->seq64 += delta > 0 ? (uint64_t)delta : delta < 0 ? 1 : 0;
	}
	dev->last_seq16 = s;
	return dev->seq64;
}

/* The device's clock on the host's CLOCK_MONOTONIC: its microseconds,
 * unwrapped, plus the smallest receive - device offset seen in this window
 * of RD_DEV_TIME_WINDOW reports and the one before (the report that waited
 * least for the host); a jump of more than a second (a device that
 * restarted its clock) starts over. */
static int64_t capture_time(rd_dev *dev, uint32_t t_us, int64_t rx_ns)
{
	if (!dev->have_time) {
		dev->have_time = 1;
		dev->time_us64 = t_us;
	} else {
		dev->time_us64 += (int32_t)(t_us - dev->last_time_us);
	}
	dev->last_time_us = t_us;
	int64_t dev_ns = dev->time_us64 * 1000;
	int64_t off = rx_ns - dev_ns;
	int64_t best =
	    dev->off_cur < dev->off_prev || !dev->off_have_prev ? dev->off_cur : dev->off_prev;
	if (best != INT64_MAX && llabs(off - best) > 1000000000LL) {
		dev->off_prev = dev->off_cur = INT64_MAX;
		dev->off_have_prev = dev->off_n = 0;
	}
	if (off < dev->off_cur)
		dev->off_cur = off;
	if (++dev->off_n >= RD_DEV_TIME_WINDOW) {
		dev->off_prev = dev->off_cur;
		dev->off_have_prev = 1;
		dev->off_cur = INT64_MAX;
		dev->off_n = 0;
	}
	best = dev->off_have_prev && dev->off_prev < dev->off_cur ? dev->off_prev : dev->off_cur;
	return dev_ns + best;
}

static void deliver(rd_devices *m, rd_dev *dev, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
                    int n, int last)
{
	rt_err e;
	dev->c.measurements += (uint64_t)n;
	if (m->sink.distances(m->sink.ctx, dev->stream, seq, capture_ns, rx_ns, dev->meas, n, last,
	                      &e)) {
		dev->c.refused++;
		rd_log_rl(&m->rl, RD_LOG_DEBUG, "device %s: %s", dev_name(dev), e.msg);
	}
	if (last)
		dev->c.frames++;
}

static void on_distances(rd_devices *m, rd_dev *dev, const rt_hid_input *in, uint64_t seq,
                         int64_t capture_ns, int64_t rx_ns)
{
	const rt_suit *s = &dev->spec->suit;
	int n = 0;
	for (int k = 0; k < in->n; k++) {
		const rt_hid_dist *h = &in->dist[k];
		if (!h->conf)
			continue;
		if (h->a >= s->nnodes) {
			unmapped(m, dev, "node", h->a);
			continue;
		}
		int b;
		if (h->b >= RT_HID_ANCHOR_BASE) {
			int ak = h->b - RT_HID_ANCHOR_BASE;
			if (ak >= s->nanchors) {
				unmapped(m, dev, "anchor", (unsigned)ak);
				continue;
			}
			b = RT_ANCHOR_NODE(ak);
		} else if (h->b >= s->nnodes) {
			unmapped(m, dev, "node", h->b);
			continue;
		} else {
			b = s->node_joint[h->b];
		}
		rt_dist_meas *o = &dev->meas[n++];
		o->a = s->node_joint[h->a];
		o->b = b;
		o->d = h->mm * dev->spec->units_per_mm;
		o->conf = h->conf / 255.0;
	}
	deliver(m, dev, seq, capture_ns, rx_ns, n, in->flags & RT_HID_FLAG_LAST);
}

/* A frame of positions becomes the distances between every pair of the
 * nodes it reported. */
static void flush_positions(rd_devices *m, rd_dev *dev)
{
	const rt_suit *s = &dev->spec->suit;
	int n = 0;
	for (int i = 0; i < s->nnodes; i++) {
		if (!(dev->pos_have >> i & 1))
			continue;
		for (int j = i + 1; j < s->nnodes; j++) {
			if (!(dev->pos_have >> j & 1))
				continue;
			double dx = dev->pos[i][0] - dev->pos[j][0],
			       dy = dev->pos[i][1] - dev->pos[j][1],
			       dz = dev->pos[i][2] - dev->pos[j][2];
			rt_dist_meas *o = &dev->meas[n++];
			o->a = s->node_joint[i];
			o->b = s->node_joint[j];
			o->d = sqrt(dx * dx + dy * dy + dz * dz) * dev->spec->units_per_mm;
			o->conf = 1;
		}
	}
	dev->pos_open = 0;
	deliver(m, dev, dev->pos_seq, dev->pos_capture_ns, dev->pos_rx_ns, n, 1);
}

static void on_positions(rd_devices *m, rd_dev *dev, const rt_hid_input *in, uint64_t seq,
                         int64_t capture_ns, int64_t rx_ns)
{
	if (dev->pos_open && dev->pos_seq != seq)
		flush_positions(m, dev); /* its last report was lost */
	if (!dev->pos_open) {
		dev->pos_open = 1;
		dev->pos_seq = seq;
		dev->pos_have = 0;
		dev->pos_capture_ns = capture_ns;
	}
	dev->pos_rx_ns = rx_ns;
	for (int k = 0; k < in->n; k++) {
		const rt_hid_pos *p = &in->pos[k];
		if (p->node >= dev->spec->suit.nnodes) {
			unmapped(m, dev, "node", p->node);
			continue;
		}
		dev->pos[p->node][0] = p->x;
		dev->pos[p->node][1] = p->y;
		dev->pos[p->node][2] = p->z;
		dev->pos_have |= 1ull << p->node;
	}
	if (in->flags & RT_HID_FLAG_LAST)
		flush_positions(m, dev);
}

void rd_dev_input(rd_devices *m, rd_dev *dev, const uint8_t *buf, size_t len, int64_t rx_ns)
{
	if (dev->state != RD_DEV_OPEN)
		return; /* read before it was closed */
	dev->c.reports++;
	dev->last_report_ns = rx_ns;
	rt_hid_input in;
	char why[160];
	/* a report longer than 64 bytes is oversized whatever it holds: only
	 * min(len, 64) bytes came with it */
	int rc = len > RT_HID_REPORT_LEN ? RT_HID_OVERSIZED : RT_HID_OK;
	if (rc)
		snprintf(why, sizeof why, "oversized: %zu bytes (a report is exactly %d)", len,
		         RT_HID_REPORT_LEN);
	else
		rc = rt_hid_parse_input(buf, len, &in, why, sizeof why);
	int drop = garbage(dev, rc != RT_HID_OK); /* only a malformed report can tip it */
	if (rc != RT_HID_OK) {
		dev->c.malformed++;
		dev->c.bad[-rc]++;
		scopy(dev->last_bad, sizeof dev->last_bad, why);
		rd_log(RD_LOG_DEBUG, "device %s: malformed report: %s", dev_name(dev), why);
		if (drop)
			ban(m, dev);
		return;
	}
	uint64_t seq = unwrap_seq(dev, in.seq);
	int64_t capture_ns = capture_time(dev, in.time_us, rx_ns);
	if (in.id == RT_HID_ID_DIST) {
		dev->c.reports_dist++;
		on_distances(m, dev, &in, seq, capture_ns, rx_ns);
	} else {
		dev->c.reports_pos++;
		on_positions(m, dev, &in, seq, capture_ns, rx_ns);
	}
}

void rd_dev_identified(rd_devices *m, rd_dev *dev, const uint8_t *buf, int len, const char *why)
{
	(void)m;
	if (dev->state != RD_DEV_OPEN)
		return;
	char w[200];
	rt_hid_ident id;
	if (len < 0) {
		dev->ident_state = -1;
		rd_log(RD_LOG_INFO,
		       "device %s: no identification (feature report 0x03: %s); used "
		       "all the same",
		       dev_name(dev), why && *why ? why : "no answer");
		return;
	}
	int rc = len > RT_HID_REPORT_LEN ? RT_HID_OVERSIZED : RT_HID_OK;
	if (rc)
		snprintf(w, sizeof w, "oversized: %d bytes", len);
	else
		rc = rt_hid_parse_ident(buf, (size_t)len, &id, w, sizeof w);
	if (rc) {
		dev->ident_state = -1;
		rd_log(RD_LOG_NOTICE, "device %s: identification malformed (%s); used all the same",
		       dev_name(dev), w);
		return;
	}
	dev->ident_state = 1;
	dev->ident = id;
	dev->c.identified++;
	const rt_suit *s = &dev->spec->suit;
	rd_log(RD_LOG_INFO,
	       "device %s: model \"%s\", protocol %u, %s, %u nodes, %u anchors, up to %u Hz",
	       dev_name(dev), id.model, id.version,
	       id.kind == RT_HID_KIND_SUIT ? "distance suit" : "position tracker", id.nodes,
	       id.anchors, id.max_rate_hz);
	if (id.version > RT_HID_PROTOCOL_VERSION)
		rd_log(
		    RD_LOG_NOTICE,
		    "device %s: protocol version %u; this daemon reads its reports as version %d",
		    dev_name(dev), id.version, RT_HID_PROTOCOL_VERSION);
	if (id.nodes > s->nnodes)
		rd_log(RD_LOG_WARNING,
		       "device %s: it has %u nodes, [device %s] maps %d: nodes %d..%u are skipped "
		       "(nodes =)",
		       dev_name(dev), id.nodes, dev_name(dev), s->nnodes, s->nnodes, id.nodes - 1u);
	if (id.anchors > s->nanchors)
		rd_log(RD_LOG_WARNING,
		       "device %s: it ranges to %u anchors, [device %s] places %d: the others are "
		       "skipped (anchors =)",
		       dev_name(dev), id.anchors, dev_name(dev), s->nanchors);
}

/* ------------------------------------------------------------ status */

static const char *state_name(rd_dev_state s)
{
	return s == RD_DEV_OPEN ? "open" : s == RD_DEV_CLOSING ? "closing" : "idle";
}

static void status(rd_devices *m, FILE *f)
{
	int64_t now = rt_now_ns();
	if (!m->ndev) {
		fprintf(f, "\ndevices: none configured\n");
		return;
	}
	int nbanned = 0;
	for (int i = 0; i < RD_DEV_MARKS; i++)
		nbanned += m->mark[i].used && m->mark[i].banned;
	fprintf(f, "\ndevices: %d configured", m->ndev);
	if (!m->enabled)
		fprintf(f, ", disabled ([devices] enabled = no)\n");
	else
		fprintf(f,
		        "; hidraw %s%s%s%s, usb %s%s%s%s; hot-plug %s; %llu scans, %llu hot-plug "
		        "events\n",
		        m->hid_on ? "on" : "off", m->hid_on ? "" : " (",
		        m->hid_on ? "" : m->hid_off_why, m->hid_on ? "" : ")",
		        m->usb_on ? "on" : "off", m->usb_on ? "" : " (",
		        m->usb_on ? "" : m->usb_off_why, m->usb_on ? "" : ")",
		        m->hotplug ? "udev events" : "periodic rescan",
		        (unsigned long long)m->scans, (unsigned long long)m->hotplug_events);
	for (int i = 0; i < m->ndev; i++) {
		rd_dev *d = m->dev[i];
		const rd_devspec *sp = d->spec;
		const rd_devctr *c = &d->c;
		fprintf(f,
		        "  %s: match %04x:%04x%s%s -> stream %s; %d nodes, %d anchors; wearer %s "
		        "(%s)\n",
		        sp->def.name, sp->def.vid, sp->def.pid, sp->def.serial[0] ? " serial " : "",
		        sp->def.serial, rd_device_stream(&sp->def), sp->suit.nnodes,
		        sp->suit.nanchors, sp->def.skeleton, rd_units_name(sp->def.units));
		if (d->state == RD_DEV_OPEN) {
			fprintf(f,
			        "    open: %s through %s, serial %s, session %016llx, for %.1f s, ",
			        d->path, d->be->name, d->serial[0] ? d->serial : "(none)",
			        (unsigned long long)d->session, (double)(now - d->since_ns) * 1e-9);
			if (d->last_report_ns)
				fprintf(f, "last report %.3f s ago\n",
				        (double)(now - d->last_report_ns) * 1e-9);
			else
				fprintf(f, "no report yet\n");
			if (d->ident_state == 1)
				fprintf(f,
				        "    model \"%s\", protocol %u, %s, %u nodes, %u anchors, "
				        "up to %u Hz\n",
				        d->ident.model, d->ident.version,
				        d->ident.kind == RT_HID_KIND_SUIT ? "suit" : "tracker",
				        d->ident.nodes, d->ident.anchors, d->ident.max_rate_hz);
			else
				fprintf(f, "    %s\n",
				        d->ident_state ? "no identification"
				                       : "identification asked");
		} else if (d->state == RD_DEV_CLOSING) {
			fprintf(f, "    closing: %s (%s)\n", d->path, d->close_reason);
		} else if (d->c.connects) {
			fprintf(f, "    not connected; the last (%s) %.1f s ago: %s\n", d->path,
			        (double)(now - d->closed_ns) * 1e-9, d->close_reason);
		} else {
			fprintf(f, "    not connected\n");
		}
		fprintf(f,
		        "    reports %llu (distances %llu, positions %llu), frames %llu, "
		        "measurements %llu, unmapped %llu, refused %llu, ring full %llu\n",
		        (unsigned long long)c->reports, (unsigned long long)c->reports_dist,
		        (unsigned long long)c->reports_pos, (unsigned long long)c->frames,
		        (unsigned long long)c->measurements, (unsigned long long)c->unmapped,
		        (unsigned long long)c->refused, (unsigned long long)c->ring_full);
		fprintf(f, "    malformed %llu (", (unsigned long long)c->malformed);
		for (int r = 1; r < RT_HID_STATUS_COUNT - 1; r++)
			fprintf(f, "%s%s %llu", r > 1 ? ", " : "", rt_hid_status_name(-r),
			        (unsigned long long)c->bad[r]);
		fprintf(f, ")%s%s\n", d->last_bad[0] ? "; the last: " : "", d->last_bad);
		fprintf(f,
		        "    connects %llu, disconnects %llu, open failures %llu, dropped for "
		        "garbage %llu\n",
		        (unsigned long long)c->connects, (unsigned long long)c->disconnects,
		        (unsigned long long)c->open_failures, (unsigned long long)c->banned);
	}
	if (nbanned) {
		fprintf(f, "  dropped until unplugged:\n");
		for (int i = 0; i < RD_DEV_MARKS; i++)
			if (m->mark[i].used && m->mark[i].banned)
				fprintf(f, "    %s: %s\n", m->mark[i].path, m->mark[i].what);
	}
}

static void counters(rd_devices *m, FILE *f)
{
	int nbanned = 0;
	for (int i = 0; i < RD_DEV_MARKS; i++)
		nbanned += m->mark[i].used && m->mark[i].banned;
#define C(k, v) fprintf(f, "devices.%s %llu\n", k, (unsigned long long)(v))
	C("configured", m->ndev);
	C("enabled", m->enabled);
	C("hidraw", m->hid_on);
	C("usb", m->usb_on);
	C("hotplug", m->hotplug);
	C("scans", m->scans);
	C("hotplug_events", m->hotplug_events);
	C("banned", nbanned);
#undef C
	for (int i = 0; i < m->ndev; i++) {
		rd_dev *d = m->dev[i];
		const rd_devctr *c = &d->c;
		const char *n = d->spec->def.name;
#define D(k, v) fprintf(f, "device.%s.%s %llu\n", n, k, (unsigned long long)(v))
		D("connected", d->state == RD_DEV_OPEN);
		D("identified", d->state == RD_DEV_OPEN && d->ident_state == 1);
		D("connects", c->connects);
		D("disconnects", c->disconnects);
		D("open_failures", c->open_failures);
		D("dropped", c->banned);
		D("reports", c->reports);
		D("reports_dist", c->reports_dist);
		D("reports_pos", c->reports_pos);
		D("frames", c->frames);
		D("measurements", c->measurements);
		D("unmapped", c->unmapped);
		D("refused", c->refused);
		D("ring_full", c->ring_full);
		D("malformed", c->malformed);
		for (int r = 1; r < RT_HID_STATUS_COUNT - 1; r++)
			fprintf(f, "device.%s.bad.%s %llu\n", n, rt_hid_status_name(-r),
			        (unsigned long long)c->bad[r]);
#undef D
		fprintf(f, "device.%s.state %s\n", n, state_name(d->state));
		fprintf(f, "device.%s.stream %s\n", n, rd_device_stream(&d->spec->def));
		fprintf(f, "device.%s.path %s\n", n, d->state != RD_DEV_IDLE ? d->path : "-");
		fprintf(f, "device.%s.backend %s\n", n, d->be ? d->be->name : "-");
	}
}

char *rd_devices_text(rd_devices *m, int want_counters)
{
	char *buf = NULL;
	size_t len = 0;
	FILE *f = open_memstream(&buf, &len);
	if (!f)
		return NULL;
	if (want_counters)
		counters(m, f);
	else
		status(m, f);
	if (fclose(f)) {
		free(buf);
		return NULL;
	}
	return buf;
}

/* ------------------------------------------------- the daemon's sink */

static void *dsink_open(void *ctx, const rd_devspec *sp, uint64_t session, rt_err *err)
{
	rd_stream *s = rd_stream_local(ctx, rd_device_stream(&sp->def), session, &sp->wearer,
	                               sp->def.units, sp->def.up_z, sp->suit.nanchors,
	                               (const double(*)[3])sp->suit.anchor, err);
	/* the rate it is set to is its frame time (the distances' temporal
	 * model steps by it); without one it is learned */
	if (s && sp->def.rate_hz > 0)
		s->rate_frame_time = 1.0f / (float)sp->def.rate_hz;
	return s;
}

static int dsink_distances(void *ctx, void *stream, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
                           const rt_dist_meas *m, int n, int end_of_frame, rt_err *err)
{
	return rd_stream_local_distances(ctx, stream, seq, capture_ns, rx_ns, m, n, end_of_frame,
	                                 err);
}

static void dsink_gone(void *ctx, void *stream)
{
	rd_stream_local_gone(ctx, stream);
}

void rd_devices_daemon_sink(rd_devsink *sink, struct rd_daemon *d)
{
	sink->ctx = d;
	sink->open = dsink_open;
	sink->distances = dsink_distances;
	sink->gone = dsink_gone;
}
