# glTF / VRM avatars: reader, humanoid loader and mapping, the avatar rig.
rt_add_test(test_avatar ${CMAKE_CURRENT_LIST_DIR}/test_avatar.c)
