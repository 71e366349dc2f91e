#!/usr/bin/perl
# Hostile VMC for a Marionette (retarget-sub --vmc), built with Protocol::OSC
# (not liblo): to 127.0.0.1:PORT, in this order,
#   5 clean bundles (Root, Hips, Spine, OK, T)          -> 5 frames
#   the 6th clean bundle cut in half                     -> dropped
#   Bone/Pos with type tags sfff                         -> dropped
#   a bundle whose only bone has a NaN                   -> dropped
#   a bundle whose only bone is not a humanoid bone      -> dropped
#   a message outside any bundle                         -> dropped
#   a bundle nested in a bundle (clean inside)           -> 1 frame
#   a bundle of 800 Bone/Pos, all "Hips"                 -> 1 frame, 1 bone
#   64 KB of zeros; 3 bytes                              -> dropped
#   1 clean bundle                                       -> 1 frame
# (8 frames in all). vmc_hostile.pl PORT
use strict;
use warnings;
use IO::Socket::INET;
use Protocol::OSC;
my $port = shift or die "usage: vmc_hostile.pl PORT\n";
my $s = IO::Socket::INET->new(PeerAddr => "127.0.0.1:$port", Proto => 'udp') or die "$!\n";
my $o = Protocol::OSC->new;
my @pose = (0, 0, 0, 0, 0, 0, 1);
sub bone { ['/VMC/Ext/Bone/Pos', 'sfffffff', $_[0], @_[1 .. 7]] }
sub clean {
  $o->bundle(undef, ['/VMC/Ext/Root/Pos', 'sfffffff', 'root', @pose], bone('Hips', 0, 0.9, 0, @pose[3 .. 6]),
             bone('Spine', 0, 0.1, 0, @pose[3 .. 6]), ['/VMC/Ext/OK', 'i', 1], ['/VMC/Ext/T', 'f', 1.5]);
}
my @send;
push @send, clean() for 1 .. 5;
my $c = clean();
push @send, substr($c, 0, length($c) / 2);
push @send, $o->bundle(undef, ['/VMC/Ext/Bone/Pos', 'sfff', 'Hips', 1, 2, 3]);
my $nan = $o->bundle(undef, bone('Hips', 0, 0, 0, 0, 0, 0, 1));
# the Hips' x: the first float after the name; NaN as IEEE bits
my $at = index($nan, "Hips\0") + 8;
substr($nan, $at, 4) = pack('N', 0x7fc00000);
push @send, $nan;
push @send, $o->bundle(undef, bone('Tail', 0, 0, 0, 0, 0, 0, 1));
push @send, $o->message('/VMC/Ext/Bone/Pos', 'sfffffff', 'Hips', @pose);
push @send, $o->bundle(undef, [undef, ['/VMC/Ext/Root/Pos', 'sfffffff', 'root', @pose], bone('Hips', 0, 0.9, 0, @pose[3 .. 6])]);
push @send, $o->bundle(undef, map { bone('Hips', 0, 0.9, 0, @pose[3 .. 6]) } 1 .. 800);
push @send, "\0" x 65000, "#bu";
push @send, clean();
for (@send) {
  $s->send($_) // die "send: $!\n";
  select(undef, undef, undef, 0.01);
}
printf "%d datagrams sent (largest %d bytes)\n", scalar(@send), (sort { $b <=> $a } map { length } @send)[0];
